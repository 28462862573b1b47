"""Telemetry into :class:`~mavlink_bridge.membership.VehicleRecord` s, with no sockets.

:class:`TelemetryHandlers` maps each received message id to a handler that updates the
vehicle's record and hands the events it implies (mode changes, low battery, mission progress)
to :class:`~mavlink_bridge.membership.Membership`. :class:`CellMap` turns a WGS84 position into
the scenario's grid cell.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.geodesy import GeoOrigin, radii_of_curvature_m
from mavlink_bridge.membership import Membership, VehicleRecord
from mavlink_bridge.mission import Firmware
from mavlink_bridge.modes import BaseModeFlag, FlightMode, decode_mode
from mavlink_bridge.readiness import is_prearm_text
from sim.config import Scenario
from sim.mavlink_enums import Autopilot

__all__ = ["CellMap", "TelemetryHandlers", "MISSION_PROTOCOL_IDS"]

log = logging.getLogger(__name__)
M = mavlink

MISSION_PROTOCOL_IDS = frozenset(
    {
        M.MAVLINK_MSG_ID_MISSION_REQUEST,
        M.MAVLINK_MSG_ID_MISSION_REQUEST_INT,
        M.MAVLINK_MSG_ID_MISSION_ACK,
        M.MAVLINK_MSG_ID_MISSION_COUNT,
        M.MAVLINK_MSG_ID_MISSION_ITEM,
        M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
    }
)
_NO_HEADING = 65535
_NO_VOLTAGE = 65535
_STATUSTEXT_KEPT = 20


@dataclass(frozen=True)
class CellMap:
    """Local tangent-plane mapping of WGS84 to the scenario's grid (row 0 at the north edge).

    :param origin_lat_deg: :param origin_lon_deg: the area's SW corner.
    :param m_per_deg_lat: :param m_per_deg_lon: metres per degree there (WGS84 radii).
    :param cell_h_m: :param cell_w_m: cell size; :param rows: :param cols: grid size.
    :param heading_deg: the grid's turn clockwise from true north (``area.heading_deg``).
    """

    origin_lat_deg: float
    origin_lon_deg: float
    m_per_deg_lat: float
    m_per_deg_lon: float
    cell_h_m: float
    cell_w_m: float
    rows: int
    cols: int
    heading_deg: float = 0.0

    @classmethod
    def of(cls, scenario: Scenario, origin: GeoOrigin) -> CellMap:
        mr, nr = radii_of_curvature_m(origin.lat_deg)
        ch, cw = scenario.cell_size_m
        return cls(
            origin.lat_deg,
            origin.lon_deg,
            math.radians(1) * float(mr),
            math.radians(1) * float(nr) * math.cos(math.radians(origin.lat_deg)),
            ch,
            cw,
            scenario.grid.rows,
            scenario.grid.cols,
            float(getattr(scenario.area, "heading_deg", 0.0) or 0.0),
        )

    def cell(self, lat_deg: float, lon_deg: float) -> tuple[int, int] | None:
        """(row, col) of a position, ``None`` outside the area."""
        y = (lat_deg - self.origin_lat_deg) * self.m_per_deg_lat
        x = (((lon_deg - self.origin_lon_deg + 180.0) % 360.0) - 180.0) * self.m_per_deg_lon
        if self.heading_deg:  # east/north -> the turned grid's frame (sim.geo)
            h = math.radians(self.heading_deg)
            c, s = math.cos(h), math.sin(h)
            x, y = x * c - y * s, x * s + y * c
        cw, ch = self.cell_w_m, self.cell_h_m
        if -1e-6 <= x <= cw * self.cols + 1e-6 and -1e-6 <= y <= ch * self.rows + 1e-6:
            c = min(int(x // cw), self.cols - 1)
            r = min(self.rows - 1 - int(y // ch), self.rows - 1)
            return (max(r, 0), max(c, 0))
        return None


class TelemetryHandlers:
    """Message handlers of the ground station (see the module docstring).

    :param membership: the rules the telemetry feeds.
    :param cell_map: maps positions to cells (``None``: no cells).
    :param our_sysid: mission protocol and command acks for other ground stations are ignored.
    """

    def __init__(self, *, membership: Membership, cell_map: CellMap | None, our_sysid: int) -> None:
        self.membership = membership
        self.cell_map = cell_map
        self.our_sysid = our_sysid
        self.table: dict[int, Callable[[VehicleRecord, Any], None]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self.on_heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self.on_sys_status,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self.on_position,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self.on_battery,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self.on_mission_current,
            M.MAVLINK_MSG_ID_MISSION_ITEM_REACHED: self.on_item_reached,
            M.MAVLINK_MSG_ID_COMMAND_ACK: self.on_command_ack,
            M.MAVLINK_MSG_ID_STATUSTEXT: self.on_statustext,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self.on_gps_raw,
        }
        for mid in MISSION_PROTOCOL_IDS:
            self.table[mid] = self.on_mission_protocol

    def on_heartbeat(self, v: VehicleRecord, m: Any) -> None:
        if m._header.srcComponent != v.compid and m.autopilot == Autopilot.INVALID:
            return  # a camera or gimbal of the vehicle
        fw = Firmware.from_autopilot(m.autopilot)
        if fw is not None:
            v.firmware = fw
        v.vehicle_type = m.type
        v.base_mode = m.base_mode
        v.armed = bool(m.base_mode & BaseModeFlag.SAFETY_ARMED)
        v.system_status = m.system_status
        old = v.mode
        if m.custom_mode != v.custom_mode or v.mode is FlightMode.UNKNOWN:
            v.custom_mode = m.custom_mode
            v.mode = decode_mode(v.firmware, m.base_mode, m.custom_mode)
        self.membership.heartbeat(v, old_mode=old, now_s=time.monotonic())

    def on_sys_status(self, v: VehicleRecord, m: Any) -> None:
        v.sensors_present = m.onboard_control_sensors_present
        v.sensors_health = m.onboard_control_sensors_health
        if m.battery_remaining >= 0:
            self.membership.battery(v, m.battery_remaining / 100.0, time.monotonic())
        if m.voltage_battery != _NO_VOLTAGE:
            v.battery_voltage_v = m.voltage_battery / 1000.0

    def on_battery(self, v: VehicleRecord, m: Any) -> None:
        if m.battery_remaining >= 0:
            self.membership.battery(v, m.battery_remaining / 100.0, time.monotonic())

    def on_gps_raw(self, v: VehicleRecord, m: Any) -> None:
        v.gps_fix_type = m.fix_type

    def on_position(self, v: VehicleRecord, m: Any) -> None:
        lat = m.lat * 1e-7
        lon = m.lon * 1e-7
        v.lat_deg = lat
        v.lon_deg = lon
        v.relative_altitude_m = m.relative_alt * 1e-3
        v.amsl_m = m.alt * 1e-3
        v.ground_speed_m_s = math.hypot(m.vx, m.vy) * 0.01
        v.heading_deg = None if m.hdg == _NO_HEADING else m.hdg * 0.01
        if self.cell_map is not None:
            v.cell = self.cell_map.cell(lat, lon)

    def on_mission_current(self, v: VehicleRecord, m: Any) -> None:
        self.membership.mission_current(v, m.seq, getattr(m, "mission_state", 0), time.monotonic())

    def on_item_reached(self, v: VehicleRecord, m: Any) -> None:
        self.membership.item_reached(v, m.seq, time.monotonic())

    def _inbox(self, m: Any, q: asyncio.Queue | None) -> None:
        if getattr(m, "target_system", 0) not in (self.our_sysid, 0):
            return
        if q is not None:
            q.put_nowait(m)

    def on_mission_protocol(self, v: VehicleRecord, m: Any) -> None:
        self._inbox(m, v.mission_inbox)

    def on_command_ack(self, v: VehicleRecord, m: Any) -> None:
        self._inbox(m, v.command_inbox)

    def on_statustext(self, v: VehicleRecord, m: Any) -> None:
        text = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
        v.statustext.append(text)
        if is_prearm_text(text):
            v.prearm_text = text
        del v.statustext[:-_STATUSTEXT_KEPT]
        log.info("vehicle %d says: %s", v.sysid, text)
