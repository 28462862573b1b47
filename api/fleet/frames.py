"""The vehicles as the API shows them (``GET /vehicles``, the ``/ws`` telemetry frames).

:meth:`VehicleFrames.public` maps a :class:`~api.fleet.interface.VehicleView` to its public dict, with the
cell it is over in the flying mission's area (or, with no mission, the paper's area at the
service's home); :meth:`VehicleFrames.loop` publishes a frame of every vehicle on the hub at
``settings.telemetry_ws_hz`` while someone listens.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from api.config import Settings
from api.fleet.interface import Fleet, VehicleView
from api.hub import Hub
from api.mission.flights import Flights
from api.mission.run import MissionRun, UavState
from sim.config import Scenario
from sim.geo import GeoOrigin

__all__ = ["VehicleFrames"]

log = logging.getLogger(__name__)


class VehicleFrames:
    """Public vehicle views and the WebSocket telemetry frames (see the module docstring)."""

    def __init__(self, *, settings: Settings, fleet: Fleet, flights: Flights, hub: Hub) -> None:
        self.settings = settings
        self.fleet = fleet
        self.flights = flights
        self.hub = hub
        self._area: MissionRun | None = None

    def _default_area(self) -> MissionRun:
        """The paper's area at the home position: the cells of vehicles when no mission flies."""
        if self._area is None:
            self._area = MissionRun(
                mission_id="",
                scenario=Scenario(),
                origin=GeoOrigin(self.settings.home_lat, self.settings.home_lon),
                planner_name=self.flights.planners.default_planner,
            )
        return self._area

    def public(self, v: VehicleView) -> dict[str, Any]:
        """One vehicle as ``GET /vehicles`` shows it."""
        run = self.flights.active_run()
        cell = None
        mission_id = None
        if (
            run is not None
            and v.sysid in run.uavs
            and run.uavs[v.sysid].state in (UavState.FLYING, UavState.WAITING)
        ):
            mission_id = run.mission_id
        area = run if run is not None else self._default_area()
        if v.lat_deg is not None and v.lon_deg is not None:
            x, y = area.local(v.lat_deg, v.lon_deg)
            if 0 <= x <= area.scenario.area.width_m and 0 <= y <= area.scenario.area.height_m:
                cell = list(area.rc(area.cell_at(x, y)))
        return {
            "sysid": v.sysid,
            "heading_deg": v.heading_deg,
            "lat": v.lat_deg,
            "lon": v.lon_deg,
            "relative_altitude_m": v.relative_altitude_m,
            "cell": cell,
            "battery_fraction": v.battery_fraction,
            "mode": v.mode,
            "armed": v.armed,
            "link_healthy": v.healthy,
            "last_heartbeat_s": v.last_heartbeat_s,
            "mission_id": mission_id,
            "msgs_received": v.msgs_received,
            "msgs_lost": v.msgs_lost,
            "ready": v.ready,
            "not_ready_reason": v.not_ready_reason,
            "position_estimated": v.position_estimated,
        }

    async def loop(self) -> None:
        """Publish a telemetry frame at ``telemetry_ws_hz`` while the hub has subscribers."""
        period = 1.0 / self.settings.telemetry_ws_hz
        while True:
            await asyncio.sleep(period)
            if not self.hub.has_subscribers:
                continue
            try:
                self.hub.publish(
                    {
                        "type": "telemetry",
                        "vehicles": [self.public(v) for v in self.fleet.vehicles().values()],
                    }
                )
            except Exception:
                log.exception("telemetry frame failed")
