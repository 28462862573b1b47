"""The control center's domain errors, and the one table that maps them to problem details.

The closed loop (:mod:`api.mission.control` and its parts, :mod:`api.mission.run`) knows nothing of HTTP: it
raises these. :data:`PROBLEMS` says which status and problem slug each one is, and
:func:`to_problem` / :func:`install_domain_error_handlers` turn one into the
``application/problem+json`` answer the routes give (:mod:`api.problems`).

Every error's message is the problem's ``detail``: one line that names what is wrong and the fix.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sim.errors import SwarmplanError

if TYPE_CHECKING:
    from fastapi import FastAPI

    from api.problems import Problem

__all__ = [
    "ControlError",
    "MissionNotFoundError",
    "MissionBusyError",
    "MissionStateError",
    "VehiclesUnavailableError",
    "SwarmFullError",
    "BatteryShortError",
    "IdempotencyKeyReusedError",
    "PreviewBusyError",
    "PlanTimeoutError",
    "RequestFieldError",
    "UnknownVehicleError",
    "CommandsUnsupportedError",
    "BatterySwapError",
    "VehicleCommandTimeoutError",
    "PROBLEMS",
    "to_problem",
    "install_domain_error_handlers",
]


class ControlError(SwarmplanError):
    """Base of the control center's domain errors (``str(err)`` is the one-line detail)."""

    #: headers the answer carries (``Retry-After`` ...)
    headers: dict[str, str] | None = None

    def extra(self) -> dict[str, Any]:
        """Members of the problem body beside ``detail`` (``errors`` for a 422)."""
        return {}


class MissionNotFoundError(ControlError, LookupError):
    """No mission with this id."""

    def __init__(self, mission_id: str) -> None:
        self.mission_id = mission_id
        super().__init__(f"no mission {mission_id}")


class MissionBusyError(ControlError):
    """Another mission is flying (one flies at a time)."""

    def __init__(self, detail: str, *, busy_mission_id: str) -> None:
        self.busy_mission_id = busy_mission_id
        super().__init__(detail)


class MissionStateError(ControlError):
    """The mission's state does not allow the call (start a flying one, abort a finished one)."""

    def __init__(self, detail: str, *, mission_id: str, state: str) -> None:
        self.mission_id = mission_id
        self.state = state
        super().__init__(detail)


class VehiclesUnavailableError(ControlError):
    """The vehicles a mission needs are not on the link."""


class SwarmFullError(ControlError):
    """No slot or no free cell is left for one more UAV."""


class BatteryShortError(ControlError):
    """No vehicle of the mission has the battery its route needs above the reserve."""

    def __init__(self, reasons: list[str]) -> None:
        self.reasons = reasons
        super().__init__(
            "no vehicle can fly its route on its battery: "
            + "; ".join(reasons)
            + " (recharge or swap the batteries, then post the mission again)"
        )


class IdempotencyKeyReusedError(ControlError):
    """An ``Idempotency-Key`` came back with a different body."""


class PreviewBusyError(ControlError):
    """A preview is being planned; one plans at a time."""

    headers = {"Retry-After": "1"}


class PlanTimeoutError(ControlError):
    """A planner did not answer within the service's bound (``plan_timeout_s``)."""

    def __init__(self, detail: str, *, planner: str, timeout_s: float) -> None:
        self.planner = planner
        self.timeout_s = timeout_s
        super().__init__(detail)


class RequestFieldError(ControlError):
    """A request the model refuses, one line per field (``area.polygon: ...``).

    :param problems: ``"field: message"`` lines (a line without ``": "`` is about ``area``).
    """

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__(problems[0] if problems else "invalid area")

    def extra(self) -> dict[str, Any]:
        errors = []
        for line in self.problems:
            field_name, _, message = line.partition(": ")
            errors.append({"field": field_name if message else "area", "message": message or line})
        return {"errors": errors}


class UnknownVehicleError(ControlError, LookupError):
    """No vehicle with this system id on the link."""

    def __init__(self, detail: str, *, sysid: int) -> None:
        self.sysid = sysid
        super().__init__(detail)


class BatterySwapError(ControlError):
    """A battery swap the service cannot do: a real vehicle (its crew swaps it), or a vehicle
    that is not on the ground and disarmed."""

    def __init__(self, detail: str, *, sysid: int, status: int = 409) -> None:
        self.sysid = sysid
        self.status = status
        super().__init__(detail)


class CommandsUnsupportedError(ControlError):
    """The link sends no commands to vehicles (a :class:`~api.fleet.interface.NullFleet`)."""

    def __init__(self, link: str) -> None:
        self.link = link
        super().__init__(f"the link {link} takes no vehicle commands")


class VehicleCommandTimeoutError(ControlError, TimeoutError):
    """A vehicle did not acknowledge an operator's command in time."""

    def __init__(self, detail: str, *, sysid: int, action: str) -> None:
        self.sysid = sysid
        self.action = action
        super().__init__(detail)


#: error class -> (HTTP status, problem slug): the one place the closed loop meets HTTP
PROBLEMS: dict[type[ControlError], tuple[int, str]] = {
    MissionNotFoundError: (404, "not-found"),
    UnknownVehicleError: (404, "not-found"),
    MissionBusyError: (409, "busy"),
    MissionStateError: (409, "bad-state"),
    VehiclesUnavailableError: (409, "vehicles-unavailable"),
    SwarmFullError: (409, "swarm-full"),
    BatteryShortError: (409, "battery-short"),
    IdempotencyKeyReusedError: (422, "idempotency-key-reused"),
    RequestFieldError: (422, "validation-error"),
    PreviewBusyError: (429, "preview-busy"),
    CommandsUnsupportedError: (501, "unsupported"),
    BatterySwapError: (409, "battery-swap-refused"),
    PlanTimeoutError: (422, "plan-timeout"),
    VehicleCommandTimeoutError: (504, "command-timeout"),
}


def status_and_slug(err: ControlError) -> tuple[int, str]:
    """The (status, slug) of ``err``: its class's entry, else its nearest base's, else 409."""
    for cls in type(err).__mro__:
        if cls in PROBLEMS:
            return PROBLEMS[cls]
    return 409, "conflict"


def to_problem(err: ControlError) -> Problem:
    """The :class:`~api.problems.Problem` that answers ``err``."""
    from api.problems import Problem

    status, slug = status_and_slug(err)
    return Problem(status, str(err), slug=slug, headers=err.headers, **err.extra())


def install_domain_error_handlers(app: FastAPI) -> None:
    """Answer every :class:`ControlError` that reaches a route as its problem (see
    :data:`PROBLEMS`): same status, slug and detail as the core's message."""
    from fastapi import Request
    from fastapi.responses import JSONResponse

    from api.problems import problem_response

    async def _domain(request: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, ControlError)
        status, slug = status_and_slug(exc)
        return problem_response(
            status=status,
            detail=str(exc),
            slug=slug,
            headers=exc.headers,
            instance=request.url.path,
            **exc.extra(),
        )

    app.add_exception_handler(ControlError, _domain)
