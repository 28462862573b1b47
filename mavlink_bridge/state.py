"""Telemetry -> swarm state: what the bridge knows of each vehicle, as immutable snapshots.

:class:`VehicleState` is one vehicle (position, grid cell, altitude, battery, mode, armed,
mission progress, link health, cells visited); :class:`SwarmSnapshot` is all of them plus what
the swarm achieved: visits per cell and demand served on the strategic cells. A cell counts as
visited when the vehicle reports ``MISSION_ITEM_REACHED`` for the waypoint over it (the hold
time there is the data collection time D_data, so reaching it means the data was collected);
the current cell comes from ``GLOBAL_POSITION_INT`` through :mod:`mavlink_bridge.geodesy`.

:meth:`SwarmSnapshot.planner_state` gives the fields of the planner's ``SwarmState`` (UAV id =
sysid - 1) without importing the planner.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from mavlink_bridge.mission import Firmware, uav_for_sysid
from mavlink_bridge.modes import FlightMode

__all__ = ["LinkHealth", "VehicleState", "SwarmSnapshot"]


@dataclass(frozen=True)
class LinkHealth:
    """:param heartbeat_age_s: since the last HEARTBEAT.
    :param msgs_received: messages from this vehicle. :param msgs_lost: gaps in its packet seq.
    :param loss_fraction: lost / (received + lost). :param rx_msgs_per_s: recent receive rate."""

    connected: bool
    heartbeat_age_s: float
    msgs_received: int
    msgs_lost: int
    loss_fraction: float
    rx_msgs_per_s: float


@dataclass(frozen=True)
class VehicleState:
    """One vehicle as the bridge last saw it. Unknown values are ``None``."""

    sysid: int
    firmware: Firmware | None
    vehicle_type: int
    mode: FlightMode
    custom_mode: int
    armed: bool
    system_status: int
    lat_deg: float | None
    lon_deg: float | None
    relative_altitude_m: float | None
    altitude_amsl_m: float | None
    ground_speed_m_s: float | None
    heading_deg: float | None
    cell: tuple[int, int] | None
    battery_fraction: float | None
    battery_voltage_v: float | None
    mission_count: int | None  # items of the mission we uploaded (None: not uploaded by us)
    mission_current_seq: int | None
    mission_reached_seq: int | None
    mission_finished: bool
    cells_visited: tuple[tuple[int, int], ...]
    in_swarm: bool
    left_reason: str | None
    link: LinkHealth
    ready: bool = False  #: ready to arm, from its own reports (:mod:`mavlink_bridge.readiness`)
    not_ready_reason: str | None = None
    position_estimated: bool = False  #: lat/lon come from a position estimate
    reached_seqs: tuple[int, ...] = ()  #: items of our last upload reached since

    @property
    def uav_id(self) -> int:
        return uav_for_sysid(self.sysid)

    def to_json(self) -> dict[str, Any]:
        return {
            "sysid": self.sysid,
            "firmware": self.firmware.value if self.firmware else None,
            "vehicle_type": self.vehicle_type,
            "mode": self.mode.value,
            "custom_mode": self.custom_mode,
            "armed": self.armed,
            "system_status": self.system_status,
            "lat_deg": self.lat_deg,
            "lon_deg": self.lon_deg,
            "relative_altitude_m": self.relative_altitude_m,
            "altitude_amsl_m": self.altitude_amsl_m,
            "ground_speed_m_s": self.ground_speed_m_s,
            "heading_deg": self.heading_deg,
            "cell": list(self.cell) if self.cell else None,
            "battery_fraction": self.battery_fraction,
            "battery_voltage_v": self.battery_voltage_v,
            "mission_count": self.mission_count,
            "mission_current_seq": self.mission_current_seq,
            "mission_reached_seq": self.mission_reached_seq,
            "mission_finished": self.mission_finished,
            "cells_visited": [list(c) for c in self.cells_visited],
            "in_swarm": self.in_swarm,
            "left_reason": self.left_reason,
            "ready": self.ready,
            "not_ready_reason": self.not_ready_reason,
            "position_estimated": self.position_estimated,
            "link": {
                "connected": self.link.connected,
                "heartbeat_age_s": self.link.heartbeat_age_s,
                "msgs_received": self.link.msgs_received,
                "msgs_lost": self.link.msgs_lost,
                "loss_fraction": self.link.loss_fraction,
                "rx_msgs_per_s": self.link.rx_msgs_per_s,
            },
        }


@dataclass(frozen=True)
class SwarmSnapshot:
    """All vehicles and the swarm's progress.

    :param visits: cell -> times a vehicle reached a waypoint over it.
    :param demand: strategic cell -> demand phi (from the scenario; empty without one).
    """

    time_s: float
    vehicles: dict[int, VehicleState]
    visits: dict[tuple[int, int], int] = field(default_factory=dict)
    demand: dict[tuple[int, int], int] = field(default_factory=dict)

    @property
    def active(self) -> list[int]:
        """Sysids in the swarm now (connected, not left)."""
        return sorted(s for s, v in self.vehicles.items() if v.in_swarm)

    @property
    def cells_visited(self) -> frozenset[tuple[int, int]]:
        return frozenset(self.visits)

    @property
    def demand_served(self) -> dict[tuple[int, int], int]:
        """Strategic cell -> visits that count towards its demand (at most the demand)."""
        return {c: min(self.visits.get(c, 0), d) for c, d in self.demand.items()}

    @property
    def remaining_demand(self) -> dict[tuple[int, int], int]:
        return {c: d - min(self.visits.get(c, 0), d) for c, d in self.demand.items()}

    def planner_state(self) -> dict[str, Any]:
        """Keyword arguments for ``planner.base.SwarmState`` (active vehicles with a known cell)."""
        cells = {
            v.uav_id: v.cell for v in self.vehicles.values() if v.in_swarm and v.cell is not None
        }
        return {
            "cells": cells,
            "remaining_demand": self.remaining_demand if self.demand else None,
            "visited": self.cells_visited,
            "battery_fraction": {
                v.uav_id: v.battery_fraction
                for v in self.vehicles.values()
                if v.in_swarm and v.battery_fraction is not None
            },
        }

    def to_json(self) -> dict[str, Any]:
        return {
            "time_s": self.time_s,
            "vehicles": {str(s): v.to_json() for s, v in sorted(self.vehicles.items())},
            "active": self.active,
            "visits": [{"cell": list(c), "count": n} for c, n in sorted(self.visits.items())],
            "demand_served": [
                {"cell": list(c), "served": n, "demand": self.demand[c]}
                for c, n in sorted(self.demand_served.items())
            ],
        }
