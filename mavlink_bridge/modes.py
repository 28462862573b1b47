"""Flight modes across firmwares: PX4's (main, sub) custom modes and ArduCopter's mode numbers
mapped to one :class:`FlightMode`.

PX4 packs ``custom_mode = main << 16 | sub << 24`` (``px4_custom_mode.h``); ArduCopter's
``custom_mode`` is the copter mode number (STABILIZE 0, AUTO 3, GUIDED 4, LOITER 5, RTL 6,
LAND 9). ``DO_SET_MODE`` (176) takes p1 = ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` and, for PX4,
p2 = main and p3 = sub; for ArduPilot, p2 = the mode number.
"""

from __future__ import annotations

from enum import IntFlag, StrEnum

from mavlink_bridge.mission import Firmware

__all__ = [
    "FlightMode",
    "BaseModeFlag",
    "decode_mode",
    "set_mode_params",
    "PX4_MODES",
    "ARDUCOPTER_MODES",
]


class FlightMode(StrEnum):
    """Firmware-neutral flight mode."""

    MANUAL = "manual"
    STABILIZED = "stabilized"
    ALTITUDE = "altitude"
    POSITION = "position"
    HOLD = "hold"  # PX4 AUTO.LOITER, ArduCopter LOITER
    MISSION = "mission"  # PX4 AUTO.MISSION, ArduCopter AUTO
    RTL = "rtl"
    LAND = "land"
    TAKEOFF = "takeoff"
    GUIDED = "guided"  # PX4 OFFBOARD, ArduCopter GUIDED
    READY = "ready"
    UNKNOWN = "unknown"


class BaseModeFlag(IntFlag):
    """``MAV_MODE_FLAG`` bits of HEARTBEAT.base_mode."""

    CUSTOM_MODE_ENABLED = 1
    TEST_ENABLED = 2
    AUTO_ENABLED = 4
    GUIDED_ENABLED = 8
    STABILIZE_ENABLED = 16
    HIL_ENABLED = 32
    MANUAL_INPUT_ENABLED = 64
    SAFETY_ARMED = 128


#: FlightMode -> (main, sub) of PX4
PX4_MODES: dict[FlightMode, tuple[int, int]] = {
    FlightMode.MANUAL: (1, 0),
    FlightMode.ALTITUDE: (2, 0),
    FlightMode.POSITION: (3, 0),
    FlightMode.READY: (4, 1),
    FlightMode.TAKEOFF: (4, 2),
    FlightMode.HOLD: (4, 3),
    FlightMode.MISSION: (4, 4),
    FlightMode.RTL: (4, 5),
    FlightMode.LAND: (4, 6),
    FlightMode.GUIDED: (6, 0),
    FlightMode.STABILIZED: (7, 0),
}
_PX4_BY_CODE = {v: k for k, v in PX4_MODES.items()}

#: FlightMode -> ArduCopter mode number
ARDUCOPTER_MODES: dict[FlightMode, int] = {
    FlightMode.STABILIZED: 0,
    FlightMode.ALTITUDE: 2,
    FlightMode.MISSION: 3,
    FlightMode.GUIDED: 4,
    FlightMode.HOLD: 5,
    FlightMode.RTL: 6,
    FlightMode.LAND: 9,
    FlightMode.POSITION: 16,
}
_APM_BY_CODE = {v: k for k, v in ARDUCOPTER_MODES.items()}
_APM_BY_CODE[21] = FlightMode.RTL  # SMART_RTL


def decode_mode(firmware: Firmware | None, base_mode: int, custom_mode: int) -> FlightMode:
    """The :class:`FlightMode` of a HEARTBEAT."""
    if not base_mode & BaseModeFlag.CUSTOM_MODE_ENABLED or firmware is None:
        return FlightMode.UNKNOWN
    if firmware is Firmware.PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        return _PX4_BY_CODE.get((main, sub if main == 4 else 0), FlightMode.UNKNOWN)
    return _APM_BY_CODE.get(custom_mode, FlightMode.UNKNOWN)


def set_mode_params(firmware: Firmware, mode: FlightMode) -> tuple[float, float, float]:
    """(p1, p2, p3) of DO_SET_MODE for ``mode``; raises ``KeyError`` if the firmware lacks it."""
    if firmware is Firmware.PX4:
        main, sub = PX4_MODES[mode]
        return (float(BaseModeFlag.CUSTOM_MODE_ENABLED), float(main), float(sub))
    return (float(BaseModeFlag.CUSTOM_MODE_ENABLED), float(ARDUCOPTER_MODES[mode]), 0.0)


def px4_custom_mode(mode: FlightMode) -> int:
    main, sub = PX4_MODES[mode]
    return (main << 16) | (sub << 24)
