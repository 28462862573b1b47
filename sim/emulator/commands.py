"""Command handlers of one emulated vehicle: COMMAND_LONG / COMMAND_INT, one function each.

A handler takes the vehicle, the seven parameters and the frame (``None`` for COMMAND_LONG) and
returns a ``MAV_RESULT``, or ``(result, followup)`` where ``followup()`` runs after the
COMMAND_ACK is sent (a message the command asked for). :data:`COMMANDS` maps command ids to
handlers; the vehicle (:mod:`sim.emulator.vehicle`) dispatches and acknowledges.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.kinematics import geodetic_to_local
from sim.emulator.telemetry import STREAMS, autopilot_version, home_position
from sim.emulator.types import FlightMode, LandedState
from sim.emulator.vehicle_core import VehicleCore
from sim.mavlink_enums import BaseModeFlag, CommandResult, MavCmd, MavFrame

__all__ = ["COMMANDS", "FORCE_DISARM_MAGIC"]

M = mavlink
FORCE_DISARM_MAGIC = 21196


def cmd_arm(v: VehicleCore, p: tuple, frame: int | None) -> int:
    if p[0] >= 0.5:
        return v.arm()
    airborne = v.landed_state is not LandedState.ON_GROUND
    if airborne and int(p[1]) != FORCE_DISARM_MAGIC:
        return CommandResult.DENIED
    v.disarm()
    return CommandResult.ACCEPTED


def cmd_takeoff(v: VehicleCore, p: tuple, frame: int | None) -> int:
    if not v.armed:
        return CommandResult.DENIED
    alt = float(p[6])
    if math.isfinite(alt) and frame in (
        MavFrame.GLOBAL_RELATIVE_ALT,
        MavFrame.GLOBAL_RELATIVE_ALT_INT,
    ):
        rel = alt
    elif math.isfinite(alt):
        rel = alt - v.cfg.home_amsl_m  # PX4: param7 is AMSL
    else:
        rel = float(v.params["MIS_TAKEOFF_ALT"])
    if rel < 1.0:
        rel = float(v.params["MIS_TAKEOFF_ALT"])
    v.takeoff_alt_m = rel
    v.enter_mode(FlightMode.TAKEOFF)
    return CommandResult.ACCEPTED


def cmd_land(v: VehicleCore, p: tuple, frame: int | None) -> int:
    v.enter_mode(FlightMode.LAND)
    return CommandResult.ACCEPTED


def cmd_rtl(v: VehicleCore, p: tuple, frame: int | None) -> int:
    v.enter_mode(FlightMode.RTL)
    return CommandResult.ACCEPTED


def cmd_mission_start(v: VehicleCore, p: tuple, frame: int | None) -> int:
    n = len(v.mission.mission)
    if n == 0:
        return CommandResult.DENIED
    if v.sim_s < v.mission_checked_sim_s:
        # PX4: the mission just uploaded is not checked yet
        v.statustext("Mission start denied! No valid mission", M.MAV_SEVERITY_CRITICAL)
        return CommandResult.DENIED
    first = int(p[0]) if math.isfinite(p[0]) else 0
    running = v.mode is FlightMode.MISSION and v.armed and not v.mission_finished
    if running and v.fw.mission_start_ignored_while_running:
        return CommandResult.ACCEPTED  # ArduCopter: accepted, and nothing happens
    if v.mission_finished:
        v.set_current(0)
    elif 0 < first < n:
        v.set_current(first)
    v.enter_mode(FlightMode.MISSION)
    return CommandResult.ACCEPTED


def cmd_set_mode(v: VehicleCore, p: tuple, frame: int | None) -> int:
    base = int(p[0])
    if not base & BaseModeFlag.CUSTOM_MODE_ENABLED:
        return CommandResult.DENIED
    mode = v.fw.mode_of(int(p[1]), int(p[2]))
    if mode is None:
        return CommandResult.DENIED
    return v.request_mode(mode)


def cmd_request_message(v: VehicleCore, p: tuple, frame: int | None) -> int | tuple:
    msgid = int(p[0])
    build = STREAMS.get(msgid)
    if build is None:
        return CommandResult.UNSUPPORTED
    msg = build(v)
    if msg is None:
        return CommandResult.TEMPORARILY_REJECTED  # e.g. no position estimate yet
    return CommandResult.ACCEPTED, lambda: v.send(msg)


def cmd_message_interval(v: VehicleCore, p: tuple, frame: int | None) -> int:
    msgid, interval_us = int(p[0]), float(p[1])
    if msgid not in STREAMS or msgid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return CommandResult.UNSUPPORTED
    if interval_us < 0:
        v.streams.pop(msgid, None)
    else:
        if interval_us == 0:
            hz = v.cfg.stream_rates_hz.get(msgid, 0.0)
            if hz <= 0:
                v.streams.pop(msgid, None)
                return CommandResult.ACCEPTED
            period = 1.0 / hz
        else:
            period = max(interval_us * 1e-6, 0.005)
        v.streams[msgid] = (period, v.now_wall_s + period)
        if v.on_stream_period is not None:
            v.on_stream_period(period)
    return CommandResult.ACCEPTED


def cmd_capabilities(v: VehicleCore, p: tuple, frame: int | None) -> tuple:
    return CommandResult.ACCEPTED, lambda: v.send(autopilot_version(v))


def cmd_home(v: VehicleCore, p: tuple, frame: int | None) -> tuple:
    return CommandResult.ACCEPTED, lambda: v.send(home_position(v))


def cmd_set_current(v: VehicleCore, p: tuple, frame: int | None) -> int:
    return CommandResult.ACCEPTED if v.set_current(int(p[0])) else CommandResult.DENIED


def cmd_change_speed(v: VehicleCore, p: tuple, frame: int | None) -> int:
    speed = float(p[1])
    if not math.isfinite(speed) or speed > 100:
        return CommandResult.DENIED
    v.cruise_m_s = v.params["MPC_XY_CRUISE"] if speed <= 0 else speed
    v.fleet.h_speed_m_s[v.slot] = v.cruise_m_s
    return CommandResult.ACCEPTED


def cmd_reposition(v: VehicleCore, p: tuple, frame: int | None) -> int:
    if not v.armed or v.landed_state is LandedState.ON_GROUND:
        return CommandResult.DENIED
    lat, lon, alt = p[4], p[5], float(p[6])
    if frame is not None:  # COMMAND_INT: degE7
        lat, lon = lat * 1e-7, lon * 1e-7
    if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90 and -180 <= lon <= 180):
        return CommandResult.DENIED
    e, n = geodetic_to_local(lat, lon, origin_lat_deg=v.origin[0], origin_lon_deg=v.origin[1])
    z = (
        v.fleet.pos_m[v.slot, 2]
        if not math.isfinite(alt)
        else alt
        - (
            0.0
            if frame in (MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT)
            else v.cfg.home_amsl_m
        )
    )
    v.enter_mode(FlightMode.HOLD)
    v.fleet.target_m[v.slot] = (float(e), float(n), max(1.0, float(z)))
    return CommandResult.ACCEPTED


COMMANDS: dict[int, Callable[[VehicleCore, tuple, int | None], int | tuple]] = {
    MavCmd.COMPONENT_ARM_DISARM: cmd_arm,
    MavCmd.NAV_TAKEOFF: cmd_takeoff,
    MavCmd.NAV_LAND: cmd_land,
    MavCmd.NAV_RETURN_TO_LAUNCH: cmd_rtl,
    MavCmd.MISSION_START: cmd_mission_start,
    MavCmd.DO_SET_MODE: cmd_set_mode,
    MavCmd.REQUEST_MESSAGE: cmd_request_message,
    MavCmd.SET_MESSAGE_INTERVAL: cmd_message_interval,
    MavCmd.REQUEST_AUTOPILOT_CAPABILITIES: cmd_capabilities,
    MavCmd.GET_HOME_POSITION: cmd_home,
    MavCmd.DO_SET_MISSION_CURRENT: cmd_set_current,
    MavCmd.DO_CHANGE_SPEED: cmd_change_speed,
    MavCmd.DO_REPOSITION: cmd_reposition,
}
