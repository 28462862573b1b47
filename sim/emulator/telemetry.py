"""Telemetry of one emulated vehicle: a builder per message, and the stream table.

Each builder reads a :class:`~sim.emulator.vehicle_core.VehicleCore` and returns the pymavlink message it
would send now; :data:`STREAMS` maps message ids to builders (what SET_MESSAGE_INTERVAL and
REQUEST_MESSAGE can ask for). The firmware's own fields (HEARTBEAT autopilot and custom mode,
the flight software version) come from the vehicle's personality
(:mod:`sim.emulator.firmware`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.fleet_arrays import NavState
from sim.emulator.kinematics import local_to_geodetic
from sim.emulator.streams import DEFAULT_STREAM_RATES_HZ, STREAM_NAMES
from sim.emulator.types import FlightMode, LandedState, VehiclePhase
from sim.emulator.vehicle_core import VehicleCore
from sim.mavlink_enums import BaseModeFlag

__all__ = [
    "DEFAULT_STREAM_RATES_HZ",
    "STREAM_NAMES",
    "STREAMS",
    "mission_current",
    "autopilot_version",
    "home_position",
]

M = mavlink

_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
)
_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
#: PX4 v1.14.0, official release
_FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255
_CELLS = 4  # a 4S pack
_CELL_FULL_V, _CELL_EMPTY_V = 4.2, 3.5


def _time_boot_ms(v: VehicleCore) -> int:
    return int((v.sim_s - v.boot_sim_s) * 1000) & 0xFFFFFFFF


def _latlon_e7(v: VehicleCore) -> tuple[int, int, float]:
    f, s = v.fleet, v.slot
    lat, lon = local_to_geodetic(
        f.pos_m[s, 0], f.pos_m[s, 1], origin_lat_deg=v.origin[0], origin_lon_deg=v.origin[1]
    )
    return int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), float(f.pos_m[s, 2])


def _velocity_ned_m_s(v: VehicleCore) -> tuple[float, float, float]:
    f, s = v.fleet, v.slot
    if not f.moving[s]:
        return 0.0, 0.0, 0.0
    d = f.target_m[s] - f.pos_m[s]
    dh = math.hypot(d[0], d[1])
    if math.isfinite(f.accel_m_s2[s]):
        vh = float(f.speed_h_m_s[s])
    else:
        vh = min(float(f.h_speed_m_s[s]), dh * 5.0)
    ve, vn = (d[0] / dh * vh, d[1] / dh * vh) if dh > 1e-6 else (0.0, 0.0)
    vu = float(np.clip(d[2] * 5.0, -f.v_speed_m_s[s], f.v_speed_m_s[s]))
    return vn, ve, -vu


def _heartbeat(v: VehicleCore) -> mavlink.MAVLink_message:
    base = (
        BaseModeFlag.CUSTOM_MODE_ENABLED
        | BaseModeFlag.AUTO_ENABLED
        | BaseModeFlag.GUIDED_ENABLED
        | BaseModeFlag.STABILIZE_ENABLED
    )
    if v.armed:
        base |= BaseModeFlag.SAFETY_ARMED
    if v.phase is not VehiclePhase.ACTIVE:
        status = M.MAV_STATE_STANDBY
    elif v.landed_state is LandedState.ON_GROUND:
        status = M.MAV_STATE_STANDBY
    elif v.low_battery_rtl:
        status = M.MAV_STATE_CRITICAL
    else:
        status = M.MAV_STATE_ACTIVE
    return v.enc.heartbeat_encode(
        M.MAV_TYPE_QUADROTOR, v.fw.autopilot, base, v.fw.custom_mode(v.mode), status, 3
    )


def _global_position_int(v: VehicleCore) -> mavlink.MAVLink_message | None:
    if not v.estimator_ready and not v.fw.position_before_ready:
        return None  # PX4 publishes no global position before it has one
    lat, lon, rel = _latlon_e7(v)
    if not v.estimator_ready:
        lat, lon = 0, 0  # ArduPilot before its EKF has an origin
    vn, ve, vd = _velocity_ned_m_s(v)
    hdg = int(math.degrees(math.atan2(ve, vn)) % 360 * 100) if (vn or ve) else 65535
    return v.enc.global_position_int_encode(
        _time_boot_ms(v),
        lat,
        lon,
        int((rel + v.cfg.home_amsl_m) * 1000),
        int(rel * 1000),
        int(vn * 100),
        int(ve * 100),
        int(vd * 100),
        hdg,
    )


def _gps_raw_int(v: VehicleCore) -> mavlink.MAVLink_message:
    lat, lon, rel = _latlon_e7(v)
    vn, ve, _ = _velocity_ned_m_s(v)
    vel = int(math.hypot(vn, ve) * 100)
    cog = int(math.degrees(math.atan2(ve, vn)) % 360 * 100) if vel else 65535
    return v.enc.gps_raw_int_encode(
        int(v.sim_s * 1e6),
        M.GPS_FIX_TYPE_3D_FIX if v.estimator_ready else M.GPS_FIX_TYPE_NO_FIX,
        lat,
        lon,
        int((rel + v.cfg.home_amsl_m) * 1000),
        80,
        120,
        vel,
        cog,
        14,
    )


def _battery_voltage_v(v: VehicleCore) -> float:
    return _CELLS * (_CELL_EMPTY_V + (_CELL_FULL_V - _CELL_EMPTY_V) * v.battery_fraction)


def _battery_current_a(v: VehicleCore) -> float:
    f, s = v.fleet, v.slot
    power = (v.cfg.p_oper_w if f.airborne[s] else 0.0) + (
        v.cfg.p_comm_w if f.collecting[s] else 0.0
    )
    return power / _battery_voltage_v(v)


def _sys_status(v: VehicleCore) -> mavlink.MAVLink_message:
    c = v.counters
    bad = c.bad_crc + c.truncated_frames
    drop = int(10_000 * bad / max(1, c.rx_datagrams)) if c.rx_datagrams else 0
    armable = (
        v.phase is VehiclePhase.ACTIVE
        and v.battery_fraction > v.cfg.low_battery_fraction
        and v.estimator_ready
    )
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK
    return v.enc.sys_status_encode(
        _SENSORS | prearm,
        _SENSORS | prearm,
        _SENSORS | (prearm if armable else 0),
        200,
        int(_battery_voltage_v(v) * 1000),
        int(_battery_current_a(v) * 100),
        int(round(v.battery_fraction * 100)),
        min(drop, 10_000),
        min(bad, 65535),
        0,
        0,
        0,
        0,
    )


def _battery_status(v: VehicleCore) -> mavlink.MAVLink_message:
    cell_mv = int(_battery_voltage_v(v) / _CELLS * 1000)
    voltages = [cell_mv] * _CELLS + [65535] * (10 - _CELLS)
    used_j = float(v.fleet.used_j[v.slot])
    used_mah = int(used_j / (_CELLS * 3.7) / 3.6)
    return v.enc.battery_status_encode(
        0,
        M.MAV_BATTERY_FUNCTION_ALL,
        M.MAV_BATTERY_TYPE_LIPO,
        32767,
        voltages,
        int(_battery_current_a(v) * 100),
        used_mah,
        int(used_j / 100),
        int(round(v.battery_fraction * 100)),
    )


def home_position(v: VehicleCore) -> mavlink.MAVLink_message:
    return v.enc.home_position_encode(
        int(round(v.home_lat_deg * 1e7)),
        int(round(v.home_lon_deg * 1e7)),
        int(v.cfg.home_amsl_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(v.sim_s * 1e6),
    )


def _extended_sys_state(v: VehicleCore) -> mavlink.MAVLink_message:
    return v.enc.extended_sys_state_encode(M.MAV_VTOL_STATE_MC, int(v.landed_state))


def mission_current(v: VehicleCore) -> mavlink.MAVLink_message:
    n = len(v.mission.mission)
    if not v.fw.reports_mission_state:
        return v.enc.mission_current_encode(v.current_seq, n, 0, 0)  # PX4 v1.16: unknown
    if n == 0:
        state = M.MISSION_STATE_NO_MISSION
    elif v.mission_finished and v._nav is not NavState.RETURN:  # ArduCopter: after landing
        state = M.MISSION_STATE_COMPLETE
    elif v.mode is FlightMode.MISSION and v.armed:
        state = M.MISSION_STATE_ACTIVE
    elif v.reached:
        state = M.MISSION_STATE_PAUSED
    else:
        state = M.MISSION_STATE_NOT_STARTED
    mode = 1 if v.mode is FlightMode.MISSION else 0
    return v.enc.mission_current_encode(v.current_seq, n, state, mode)


def _attitude(v: VehicleCore) -> mavlink.MAVLink_message:
    vn, ve, _ = _velocity_ned_m_s(v)
    yaw = math.atan2(ve, vn) if (vn or ve) else 0.0
    return v.enc.attitude_encode(_time_boot_ms(v), 0.0, 0.0, yaw, 0.0, 0.0, 0.0)


def _vfr_hud(v: VehicleCore) -> mavlink.MAVLink_message:
    vn, ve, vd = _velocity_ned_m_s(v)
    speed = math.hypot(vn, ve)
    hdg = int(math.degrees(math.atan2(ve, vn)) % 360) if speed else 0
    alt = float(v.fleet.pos_m[v.slot, 2]) + v.cfg.home_amsl_m
    return v.enc.vfr_hud_encode(speed, speed, hdg, 50 if v.armed else 0, alt, -vd)


def autopilot_version(v: VehicleCore) -> mavlink.MAVLink_message:
    return v.enc.autopilot_version_encode(
        _CAPABILITIES,
        _FLIGHT_SW_VERSION,
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        0x26AC,
        0x0011,
        0x5357_0000_0000 + v.sysid,
        [0] * 18,
    )


STREAMS: dict[int, Callable[[VehicleCore], mavlink.MAVLink_message | None]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw_int,
    M.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position_int,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    M.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: _battery_status,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
}
