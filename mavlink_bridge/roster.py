"""What the ground station knows of its vehicles: the records, readiness, state snapshots, the
wait for vehicles to appear, and the event stream."""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator, Callable, Sequence
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.errors import VehicleNotFoundError
from mavlink_bridge.events import SwarmEvent
from mavlink_bridge.membership import VehicleRecord
from mavlink_bridge.readiness import Readiness, position_estimated, readiness
from mavlink_bridge.state import LinkHealth, SwarmSnapshot, VehicleState

if TYPE_CHECKING:
    from mavlink_bridge.events import EventHub
    from mavlink_bridge.membership import Membership
    from mavlink_bridge.transport import Endpoint

__all__ = ["RosterView"]

log = logging.getLogger(__name__)
M = mavlink


class RosterView:
    """Queries over the vehicles (a part of :class:`~mavlink_bridge.link.GroundStation`).

    Reads ``membership`` (:class:`~mavlink_bridge.membership.Membership`) and the events hub;
    changes nothing on the link.
    """

    if TYPE_CHECKING:  # set by GroundStation.__init__
        endpoint: Endpoint
        low_battery_fraction: float
        _vehicles: dict[int, VehicleRecord]
        _membership: Membership
        _hub: EventHub
        _demand: dict[tuple[int, int], int]

    def vehicles(self) -> list[int]:
        """Sysids heard on the link (connected or not)."""
        return sorted(self._vehicles)

    def _vehicle(self, sysid: int) -> VehicleRecord:
        v = self._vehicles.get(sysid)
        if v is None:
            raise VehicleNotFoundError(
                f"vehicle {sysid}: no heartbeat seen on {self.endpoint.url}; "
                f"vehicles heard: {self.vehicles() or 'none'}",
                sysid=sysid,
            )
        return v

    def readiness(self, sysid: int) -> Readiness:
        """Whether vehicle ``sysid`` may be armed, from its own reports, and why not."""
        return readiness(self._vehicle(sysid), low_battery_fraction=self.low_battery_fraction)

    def vehicle_state(self, sysid: int) -> VehicleState:
        return self._state_of(self._vehicle(sysid), time.monotonic())

    def _state_of(self, v: VehicleRecord, now: float) -> VehicleState:
        age = now - v.last_heartbeat_s
        total = v.msgs + v.lost_msgs
        r = readiness(v, low_battery_fraction=self.low_battery_fraction)
        return VehicleState(
            sysid=v.sysid,
            firmware=v.firmware,
            vehicle_type=v.vehicle_type,
            mode=v.mode,
            custom_mode=v.custom_mode,
            armed=v.armed,
            system_status=v.system_status,
            lat_deg=v.lat_deg,
            lon_deg=v.lon_deg,
            relative_altitude_m=v.relative_altitude_m,
            altitude_amsl_m=v.amsl_m,
            ground_speed_m_s=v.ground_speed_m_s,
            heading_deg=v.heading_deg,
            cell=v.cell,
            battery_fraction=v.battery_fraction,
            battery_voltage_v=v.battery_voltage_v,
            mission_count=len(v.mission) if v.mission is not None else None,
            mission_current_seq=v.mission_current,
            mission_reached_seq=v.mission_reached,
            mission_finished=v.mission_finished,
            cells_visited=tuple(v.cells_visited),
            reached_seqs=tuple(sorted(v.reached_seqs)),
            in_swarm=not v.lost and v.left_reason is None,
            left_reason=v.left_reason.value if v.left_reason else None,
            ready=r.ready,
            not_ready_reason=r.reason,
            position_estimated=position_estimated(v),
            link=LinkHealth(
                connected=not v.lost,
                heartbeat_age_s=age,
                msgs_received=v.msgs,
                msgs_lost=v.lost_msgs,
                loss_fraction=v.lost_msgs / total if total else 0.0,
                rx_msgs_per_s=v.rate_msgs_per_s,
            ),
        )

    def snapshot(self) -> SwarmSnapshot:
        """Every vehicle and the swarm's visits and demand served, now."""
        now = time.monotonic()
        return SwarmSnapshot(
            time_s=now,
            vehicles={s: self._state_of(v, now) for s, v in self._vehicles.items()},
            visits=dict(self._membership.visits),
            demand=dict(self._demand),
        )

    async def wait_vehicles(
        self,
        count: int | None = None,
        *,
        sysids: Sequence[int] | None = None,
        timeout_s: float = 10.0,
    ) -> list[int]:
        """Wait until ``count`` vehicles (or all of ``sysids``) are connected; returns the sysids.
        Raises :class:`VehicleNotFoundError` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            connected = [s for s, v in self._vehicles.items() if not v.lost]
            if sysids is not None and all(s in connected for s in sysids):
                return sorted(sysids)
            if sysids is None and len(connected) >= (count or 1):
                return sorted(connected)
            if time.monotonic() >= deadline:
                want = f"sysids {list(sysids)}" if sysids is not None else f"{count or 1} vehicles"
                raise VehicleNotFoundError(
                    f"waited {timeout_s} s for {want} on {self.endpoint.url}; "
                    f"heard {sorted(connected) or 'none'}"
                )
            await asyncio.sleep(0.02)

    # ---- events ------------------------------------------------------------------------------

    def events(self) -> AsyncIterator[SwarmEvent]:
        """Async iterator over events from now on (ends when the station closes)."""
        return self._hub.stream()

    def on_event(self, callback: Callable[[SwarmEvent], Any]) -> Callable[[], None]:
        """Call ``callback(event)`` on each event; returns the unsubscribe function."""
        return self._hub.subscribe(callback)

    @property
    def event_history(self) -> list[SwarmEvent]:
        return list(self._hub.history)
