"""Flight modes across firmwares: PX4's (main, sub) custom modes and ArduCopter's mode numbers
mapped to one :class:`FlightMode` (defined once, in :mod:`sim.mavlink_enums`; re-exported here).

PX4 packs ``custom_mode = main << 16 | sub << 24`` (``px4_custom_mode.h``); ArduCopter's
``custom_mode`` is the copter mode number (STABILIZE 0, AUTO 3, GUIDED 4, LOITER 5, RTL 6,
LAND 9). ``DO_SET_MODE`` (176) takes p1 = ``MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` and, for PX4,
p2 = main and p3 = sub; for ArduPilot, p2 = the mode number.
"""

from __future__ import annotations

from sim.mavlink_enums import (
    ARDUCOPTER_MODES,
    PX4_MODES,
    BaseModeFlag,
    Firmware,
    FlightMode,
    decode_mode,
    px4_custom_mode,
    set_mode_params,
)

__all__ = [
    "FlightMode",
    "BaseModeFlag",
    "Firmware",
    "decode_mode",
    "set_mode_params",
    "px4_custom_mode",
    "PX4_MODES",
    "ARDUCOPTER_MODES",
]
