"""What the control center needs from the vehicles, as one small interface.

:class:`Fleet` is all the closed loop sees of MAVLink: a snapshot of every vehicle, a stream of
join/leave/finish events, and the mission calls. :class:`api.fleet.bridge.BridgeFleet` implements it
over :mod:`mavlink_bridge`; tests of the REST layer use :class:`NullFleet` (no vehicles).
Keeping the seam here means the bridge's API is touched in one file only.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

from api.errors import CommandsUnsupportedError
from sim.config import Scenario

__all__ = [
    "FleetEventKind",
    "FleetEvent",
    "VehicleView",
    "Fleet",
    "NullFleet",
    "ARM_READY_TIMEOUT_S",
]

#: how long arming waits for a vehicle to report itself ready, retrying refused arms (s)
ARM_READY_TIMEOUT_S = 30.0


class FleetEventKind(StrEnum):
    JOINED = "joined"
    LEFT = "left"
    REJOINED = "rejoined"
    FINISHED = "mission_finished"


@dataclass(frozen=True)
class FleetEvent:
    kind: FleetEventKind
    sysid: int
    reason: str = ""
    data: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class VehicleView:
    """One vehicle as the ground station last saw it."""

    sysid: int
    lat_deg: float | None
    lon_deg: float | None
    relative_altitude_m: float | None
    battery_fraction: float | None
    mode: str
    armed: bool
    in_air: bool
    last_heartbeat_s: float | None  #: seconds since the last heartbeat
    healthy: bool
    mission_current: int | None = None
    mission_finished: bool = False
    msgs_received: int = 0
    msgs_lost: int = 0  #: gaps in the vehicle's packet sequence numbers
    ready: bool = (
        True  #: ready to arm, by its own reports (pre-arm checks, GPS fix, position estimate)
    )
    not_ready_reason: str | None = None
    position_estimated: bool = True  #: lat/lon are an estimate the vehicle has (else they are None)
    heading_deg: float | None = None  #: 0..360, clockwise from true north; None: not reported
    #: the (row, col) of every waypoint of ours it reported reached (MISSION_ITEM_REACHED), in
    #: order, since the link first saw it; () where the link does not tell
    reached_cells: tuple[tuple[int, int], ...] = ()


class Fleet(Protocol):
    """The vehicles on the link (see the module docstring)."""

    description: str

    async def start(self) -> None: ...

    async def close(self) -> None: ...

    def vehicles(self) -> dict[int, VehicleView]: ...

    async def next_event(self) -> FleetEvent: ...

    async def upload(
        self,
        sysid: int,
        *,
        plan_json: dict[str, Any],
        uav_id: int,
        origin: tuple[float, float],
        scenario: Scenario,
        airborne: bool,
    ) -> int:
        """Build and upload the UAV's mission; returns the number of items."""
        ...

    async def fly(self, sysid: int, *, airborne: bool) -> None:
        """Start the uploaded mission: on the ground, arm once ready and take off; in the air,
        fly the new mission from its first item (confirmed by the vehicle)."""
        ...

    async def return_to_launch(self, sysid: int) -> None: ...

    async def return_all(self, sysids: list[int], *, timeout_s: float = 10.0) -> dict[int, Any]:
        """RTL to every vehicle in ``sysids`` at once; each one's acknowledged outcome by sysid
        (:class:`~mavlink_bridge.operations.CommandOutcome`: ``.confirmed``, ``.kind``,
        ``.detail``, ``.to_json()``)."""
        ...

    def link_counters(self) -> dict[str, Any]:
        """The link's counters (``link``, ``vehicles``, ``events``)."""
        ...

    async def command(self, sysid: int, action: str) -> None:
        """An operator's command (``rtl``, ``land``, ``hold``), returning once the vehicle's
        COMMAND_ACK says ACCEPTED; raises :class:`~mavlink_bridge.errors.CommandDeniedError`
        for any other result, a :class:`TimeoutError` when no ack comes, :class:`LookupError`
        for a vehicle not on the link and :class:`~api.errors.CommandsUnsupportedError` when the
        link sends no commands."""
        ...

    async def download(self, sysid: int) -> list[tuple[float, float, float]]:
        """The vehicle's mission as (lat_deg, lon_deg, alt_m) of its positioned items."""
        ...


class NullFleet:
    """A link with no vehicles: every call about a vehicle fails (REST-only tests, planning)."""

    description = "none"

    def __init__(self) -> None:
        self._events: asyncio.Queue[FleetEvent] = asyncio.Queue()

    async def start(self) -> None:
        return None

    async def close(self) -> None:
        return None

    def vehicles(self) -> dict[int, VehicleView]:
        return {}

    async def next_event(self) -> FleetEvent:
        return await self._events.get()

    async def upload(self, sysid: int, **kwargs: Any) -> int:
        raise LookupError(f"vehicle {sysid} is not on the link")

    async def fly(self, sysid: int, *, airborne: bool) -> None:
        raise LookupError(f"vehicle {sysid} is not on the link")

    async def return_to_launch(self, sysid: int) -> None:
        raise LookupError(f"vehicle {sysid} is not on the link")

    async def command(self, sysid: int, action: str) -> None:
        raise CommandsUnsupportedError(self.description)

    async def return_all(self, sysids: list[int], *, timeout_s: float = 10.0) -> dict[int, Any]:
        from mavlink_bridge.operations import CommandOutcome, OutcomeKind

        return {s: CommandOutcome(s, OutcomeKind.NOT_ON_LINK, "no link") for s in sysids}

    def link_counters(self) -> dict[str, Any]:
        return {"link": {}, "vehicles": {}, "events": []}

    async def download(self, sysid: int) -> list[tuple[float, float, float]]:
        raise LookupError(f"vehicle {sysid} is not on the link")
