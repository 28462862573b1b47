"""The telemetry streams an emulated vehicle knows: their names and default rates.

Plain tables of MAVLink message ids, kept apart from the message builders of
:mod:`sim.emulator.telemetry` (which re-exports them) so that the vehicle's configuration
(:mod:`sim.emulator.fleet_arrays`) can name its default rates without importing the builders,
which read the vehicle.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["DEFAULT_STREAM_RATES_HZ", "STREAM_NAMES"]

M = mavlink

#: default telemetry rates by message id (Hz, wall clock); GLOBAL_POSITION_INT follows
#: ``telemetry_hz``
DEFAULT_STREAM_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
}
STREAM_NAMES: dict[str, int] = {
    "HEARTBEAT": M.MAVLINK_MSG_ID_HEARTBEAT,
    "SYS_STATUS": M.MAVLINK_MSG_ID_SYS_STATUS,
    "GPS_RAW_INT": M.MAVLINK_MSG_ID_GPS_RAW_INT,
    "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
    "GLOBAL_POSITION_INT": M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "MISSION_CURRENT": M.MAVLINK_MSG_ID_MISSION_CURRENT,
    "VFR_HUD": M.MAVLINK_MSG_ID_VFR_HUD,
    "BATTERY_STATUS": M.MAVLINK_MSG_ID_BATTERY_STATUS,
    "HOME_POSITION": M.MAVLINK_MSG_ID_HOME_POSITION,
    "EXTENDED_SYS_STATE": M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "AUTOPILOT_VERSION": M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
}
