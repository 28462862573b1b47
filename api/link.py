"""The MAVLink side of the service: :class:`BridgeFleet` (the :class:`~api.fleet.Fleet` over
:mod:`mavlink_bridge`), the built-in emulator's start, and mission file export."""

from __future__ import annotations

import json
import logging
from typing import Any

from sim.config import Scenario

__all__ = ["export_mission", "mission_items"]

log = logging.getLogger(__name__)


def mission_items(*, plan_json: dict[str, Any], uav_id: int, origin: tuple[float, float], scenario: Scenario,
                  firmware: str, airborne: bool = False) -> list[Any]:
    """The bridge's mission items for one UAV; for a UAV already in the air the takeoff item is
    left out (it flies on from where it is)."""
    from dataclasses import replace

    from mavlink_bridge.geodesy import GeoOrigin
    from mavlink_bridge.mission import build_mission, first_flight_seq

    items = build_mission(plan_json, uav_id, origin=GeoOrigin(*origin), scenario=scenario, firmware=firmware)
    if airborne:
        k = first_flight_seq(firmware)
        items = items[:k] + [it for it in items[k:] if int(it.command) != 22]
        items = [replace(it, seq=j, current=1 if j == 0 else 0) for j, it in enumerate(items)]
    return items


def export_mission(*, plan_json: dict[str, Any], uav_id: int, origin: tuple[float, float], scenario: Scenario,
                   firmware: str, fmt: str) -> str:
    """One UAV's mission as a QGroundControl ``.plan`` (``fmt="plan"``) or Mission Planner
    ``.waypoints`` text."""
    from mavlink_bridge.formats import to_qgc_plan, to_waypoints

    items = mission_items(plan_json=plan_json, uav_id=uav_id, origin=origin, scenario=scenario, firmware=firmware)
    if fmt == "plan":
        return json.dumps(to_qgc_plan(items, firmware=firmware, cruise_speed_m_s=scenario.uav.speed_m_s), indent=2)
    return to_waypoints(items, firmware=firmware)
