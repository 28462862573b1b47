"""The domain errors of the closed loop and the one table that maps them to problems (issue 14
§5): the same status, slug and detail as the problems the core used to raise itself."""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.testclient import TestClient

from api.errors import (
    PROBLEMS,
    BatteryShortError,
    BatterySwapError,
    CommandsUnsupportedError,
    ControlError,
    IdempotencyKeyReusedError,
    MissionBusyError,
    MissionNotFoundError,
    MissionStateError,
    PlanTimeoutError,
    PreviewBusyError,
    RequestFieldError,
    SwarmFullError,
    UnknownVehicleError,
    VehicleCommandTimeoutError,
    VehiclesUnavailableError,
    install_domain_error_handlers,
    to_problem,
)
from api.problems import install_problem_handlers

#: (error, status, slug) as the routes answered before the core raised domain errors
CASES: list[tuple[ControlError, int, str]] = [
    (MissionNotFoundError("m1"), 404, "not-found"),
    (UnknownVehicleError("no vehicle 9 on the link", sysid=9), 404, "not-found"),
    (MissionBusyError("mission m0 is still flying", busy_mission_id="m0"), 409, "busy"),
    (MissionStateError("mission m1 is flying", mission_id="m1", state="flying"), 409, "bad-state"),
    (VehiclesUnavailableError("no vehicle is on the link"), 409, "vehicles-unavailable"),
    (SwarmFullError("the swarm is full"), 409, "swarm-full"),
    (IdempotencyKeyReusedError("used with a different body"), 422, "idempotency-key-reused"),
    (RequestFieldError(["area.polygon: not closed"]), 422, "validation-error"),
    (PlanTimeoutError("too slow", planner="exact", timeout_s=1.0), 422, "plan-timeout"),
    (PreviewBusyError("a preview is being planned"), 429, "preview-busy"),
    (CommandsUnsupportedError("fake://mute"), 501, "unsupported"),
    (VehicleCommandTimeoutError("no ack", sysid=7, action="hold"), 504, "command-timeout"),
    (BatteryShortError(["vehicle 2: its route needs 9 kJ"]), 409, "battery-short"),
    (BatterySwapError("vehicle 2 is in the air", sysid=2), 409, "battery-swap-refused"),
]


def test_every_domain_error_has_its_problem():
    assert {type(e) for e, _, _ in CASES} == set(PROBLEMS)
    for err, status, slug in CASES:
        p = to_problem(err)
        assert (p.status_code, p.slug, p.detail) == (status, slug, str(err)), err


def test_the_handlers_answer_a_domain_error_as_its_problem():
    app = FastAPI()
    install_problem_handlers(app)
    install_domain_error_handlers(app)

    @app.get("/boom/{k}")
    async def boom(k: int) -> None:
        raise CASES[k][0]

    with TestClient(app) as c:
        for k, (err, status, slug) in enumerate(CASES):
            r = c.get(f"/boom/{k}")
            assert r.status_code == status, (err, r.text)
            assert r.headers["content-type"].startswith("application/problem+json")
            body = r.json()
            assert body["type"].endswith("/" + slug) and body["detail"] == str(err), body
        assert c.get("/boom/9").headers["Retry-After"] == "1"  # the preview's
        r = c.get("/boom/7")
        assert r.json()["errors"] == [{"field": "area.polygon", "message": "not closed"}]
    assert CommandsUnsupportedError("fake://mute").args[0] == (
        "the link fake://mute takes no vehicle commands"
    )


def test_a_plan_past_pomos_size_bound_is_a_422_naming_the_planner(client, auth):
    """Schemathesis found 500s: pomo's size refusal (``PlanSizeError``) was no problem type."""
    body = {"grid": {"rows": 17, "cols": 17}, "planner": "pomo", "start": False}
    r = client.post("/missions", json=body, headers=auth)
    assert r.status_code == 422, r.text
    assert r.json()["errors"][0]["field"] == "planner" and "17x17" in r.json()["detail"]
    r = client.post("/missions/preview", json=body, headers=auth)
    assert r.status_code == 422, r.text
