"""The MAVLink vocabulary of swarmplan: every protocol enum once, for the emulator and the bridge.

Both sides of the link -- the emulated vehicle (:mod:`sim.emulator`) and the ground station
(:mod:`mavlink_bridge`) -- name protocol numbers through this module instead of writing them
raw (``ack.result == MissionResult.INVALID``, not ``ack.result == 5``). The numbers come from
pymavlink's ``common`` dialect (and ``ardupilotmega`` for ArduCopter's modes), so they are the
library's, not ours; PX4's custom modes are not in any dialect and follow ``px4_custom_mode.h``.

========================  ============================  ========================================
enum                      MAVLink                       used for
========================  ============================  ========================================
:class:`MavCmd`           ``MAV_CMD``                   mission items and COMMAND_LONG/INT
:class:`MavFrame`         ``MAV_FRAME``                 mission item frames
:class:`MissionType`      ``MAV_MISSION_TYPE``          mission / fence / rally plans
:class:`MissionResult`    ``MAV_MISSION_RESULT``        MISSION_ACK.type
:class:`CommandResult`    ``MAV_RESULT``                COMMAND_ACK.result
:class:`LandedState`      ``MAV_LANDED_STATE``          EXTENDED_SYS_STATE.landed_state
:class:`Autopilot`        ``MAV_AUTOPILOT``             HEARTBEAT.autopilot
:class:`BaseModeFlag`     ``MAV_MODE_FLAG``             HEARTBEAT.base_mode bits
:class:`Px4MainMode`      PX4 ``custom_mode`` bits      HEARTBEAT.custom_mode, DO_SET_MODE p2
:class:`Px4AutoSubMode`   PX4 ``custom_mode`` bits      HEARTBEAT.custom_mode, DO_SET_MODE p3
:class:`CopterMode`       ``COPTER_MODE``               ArduCopter's custom_mode
:class:`FlightMode`       (firmware-neutral)            what a vehicle flies, on either side
:class:`Firmware`         (the flight stack)            mission conventions, personalities
========================  ============================  ========================================

This is the one module of :mod:`sim` outside :mod:`sim.emulator` that imports pymavlink: it
imports only the dialect's constants (no connection code), because the bridge must not import
the emulator and the two must share one vocabulary.
"""

from __future__ import annotations

from enum import IntEnum, IntFlag, StrEnum

from pymavlink.dialects.v20 import ardupilotmega as _apm
from pymavlink.dialects.v20 import common as _m

from sim.errors import SwarmplanError

__all__ = [
    "MavCmd",
    "MavFrame",
    "MissionType",
    "MissionResult",
    "CommandResult",
    "LandedState",
    "Autopilot",
    "BaseModeFlag",
    "Px4MainMode",
    "Px4AutoSubMode",
    "CopterMode",
    "FlightMode",
    "Firmware",
    "FirmwareError",
    "GLOBAL_FRAMES",
    "ABSOLUTE_FRAMES",
    "RELATIVE_FRAMES",
    "TERRAIN_FRAMES",
    "POSITION_COMMANDS",
    "PX4_MODES",
    "ARDUCOPTER_MODES",
    "px4_custom_mode",
    "decode_mode",
    "set_mode_params",
]


class MavCmd(IntEnum):
    """The ``MAV_CMD`` values swarmplan builds, sends or answers (others pass through as ints)."""

    NAV_WAYPOINT = _m.MAV_CMD_NAV_WAYPOINT
    NAV_LOITER_UNLIM = _m.MAV_CMD_NAV_LOITER_UNLIM
    NAV_LOITER_TURNS = _m.MAV_CMD_NAV_LOITER_TURNS
    NAV_LOITER_TIME = _m.MAV_CMD_NAV_LOITER_TIME
    NAV_RETURN_TO_LAUNCH = _m.MAV_CMD_NAV_RETURN_TO_LAUNCH
    NAV_LAND = _m.MAV_CMD_NAV_LAND
    NAV_TAKEOFF = _m.MAV_CMD_NAV_TAKEOFF
    NAV_SPLINE_WAYPOINT = _m.MAV_CMD_NAV_SPLINE_WAYPOINT
    NAV_VTOL_TAKEOFF = _m.MAV_CMD_NAV_VTOL_TAKEOFF
    NAV_VTOL_LAND = _m.MAV_CMD_NAV_VTOL_LAND
    NAV_DELAY = _m.MAV_CMD_NAV_DELAY
    CONDITION_DELAY = _m.MAV_CMD_CONDITION_DELAY
    DO_SET_MODE = _m.MAV_CMD_DO_SET_MODE
    DO_JUMP = _m.MAV_CMD_DO_JUMP
    DO_CHANGE_SPEED = _m.MAV_CMD_DO_CHANGE_SPEED
    DO_SET_HOME = _m.MAV_CMD_DO_SET_HOME
    DO_REPOSITION = _m.MAV_CMD_DO_REPOSITION
    DO_SET_MISSION_CURRENT = _m.MAV_CMD_DO_SET_MISSION_CURRENT
    GET_HOME_POSITION = _m.MAV_CMD_GET_HOME_POSITION
    MISSION_START = _m.MAV_CMD_MISSION_START
    COMPONENT_ARM_DISARM = _m.MAV_CMD_COMPONENT_ARM_DISARM
    SET_MESSAGE_INTERVAL = _m.MAV_CMD_SET_MESSAGE_INTERVAL
    REQUEST_MESSAGE = _m.MAV_CMD_REQUEST_MESSAGE
    REQUEST_AUTOPILOT_CAPABILITIES = _m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
    VIDEO_START_CAPTURE = _m.MAV_CMD_VIDEO_START_CAPTURE
    VIDEO_STOP_CAPTURE = _m.MAV_CMD_VIDEO_STOP_CAPTURE
    IMAGE_START_CAPTURE = _m.MAV_CMD_IMAGE_START_CAPTURE
    IMAGE_STOP_CAPTURE = _m.MAV_CMD_IMAGE_STOP_CAPTURE
    CONDITION_YAW = _m.MAV_CMD_CONDITION_YAW
    DO_SET_ROI_LOCATION = _m.MAV_CMD_DO_SET_ROI_LOCATION
    DO_SET_ROI_NONE = _m.MAV_CMD_DO_SET_ROI_NONE
    DO_SET_SERVO = _m.MAV_CMD_DO_SET_SERVO
    DO_LAND_START = _m.MAV_CMD_DO_LAND_START
    DO_DIGICAM_CONTROL = _m.MAV_CMD_DO_DIGICAM_CONTROL
    DO_MOUNT_CONTROL = _m.MAV_CMD_DO_MOUNT_CONTROL
    DO_GIMBAL_MANAGER_PITCHYAW = _m.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
    DO_SET_CAM_TRIGG_DIST = _m.MAV_CMD_DO_SET_CAM_TRIGG_DIST
    NAV_FENCE_RETURN_POINT = _m.MAV_CMD_NAV_FENCE_RETURN_POINT
    NAV_FENCE_POLYGON_VERTEX_INCLUSION = _m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
    NAV_FENCE_POLYGON_VERTEX_EXCLUSION = _m.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
    NAV_FENCE_CIRCLE_INCLUSION = _m.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
    NAV_FENCE_CIRCLE_EXCLUSION = _m.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
    NAV_RALLY_POINT = _m.MAV_CMD_NAV_RALLY_POINT


class MavFrame(IntEnum):
    """``MAV_FRAME`` values that mission items use (the rest of the enum passes as ints)."""

    GLOBAL = _m.MAV_FRAME_GLOBAL
    LOCAL_NED = _m.MAV_FRAME_LOCAL_NED
    MISSION = _m.MAV_FRAME_MISSION
    GLOBAL_RELATIVE_ALT = _m.MAV_FRAME_GLOBAL_RELATIVE_ALT
    LOCAL_ENU = _m.MAV_FRAME_LOCAL_ENU
    GLOBAL_INT = _m.MAV_FRAME_GLOBAL_INT
    GLOBAL_RELATIVE_ALT_INT = _m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    LOCAL_OFFSET_NED = _m.MAV_FRAME_LOCAL_OFFSET_NED
    BODY_NED = _m.MAV_FRAME_BODY_NED
    BODY_OFFSET_NED = _m.MAV_FRAME_BODY_OFFSET_NED
    GLOBAL_TERRAIN_ALT = _m.MAV_FRAME_GLOBAL_TERRAIN_ALT
    GLOBAL_TERRAIN_ALT_INT = _m.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT


#: frames whose x/y are latitude/longitude
GLOBAL_FRAMES = frozenset(
    {
        MavFrame.GLOBAL,
        MavFrame.GLOBAL_RELATIVE_ALT,
        MavFrame.GLOBAL_INT,
        MavFrame.GLOBAL_RELATIVE_ALT_INT,
        MavFrame.GLOBAL_TERRAIN_ALT,
        MavFrame.GLOBAL_TERRAIN_ALT_INT,
    }
)
#: global frames with z above mean sea level
ABSOLUTE_FRAMES = frozenset({MavFrame.GLOBAL, MavFrame.GLOBAL_INT})
#: global frames with z relative to home
RELATIVE_FRAMES = frozenset({MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT})
#: global frames with z above the terrain
TERRAIN_FRAMES = frozenset({MavFrame.GLOBAL_TERRAIN_ALT, MavFrame.GLOBAL_TERRAIN_ALT_INT})

#: commands whose p5..p7 are a position
POSITION_COMMANDS = frozenset(
    {
        MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_LOITER_UNLIM,
        MavCmd.NAV_LOITER_TURNS,
        MavCmd.NAV_LOITER_TIME,
        MavCmd.NAV_LAND,
        MavCmd.NAV_TAKEOFF,
        MavCmd.NAV_SPLINE_WAYPOINT,
        MavCmd.NAV_VTOL_TAKEOFF,
        MavCmd.NAV_VTOL_LAND,
    }
)


class MissionType(IntEnum):
    """``MAV_MISSION_TYPE``."""

    MISSION = _m.MAV_MISSION_TYPE_MISSION
    FENCE = _m.MAV_MISSION_TYPE_FENCE
    RALLY = _m.MAV_MISSION_TYPE_RALLY
    ALL = _m.MAV_MISSION_TYPE_ALL


class MissionResult(IntEnum):
    """``MAV_MISSION_RESULT`` (MISSION_ACK.type)."""

    ACCEPTED = _m.MAV_MISSION_ACCEPTED
    ERROR = _m.MAV_MISSION_ERROR
    UNSUPPORTED_FRAME = _m.MAV_MISSION_UNSUPPORTED_FRAME
    UNSUPPORTED = _m.MAV_MISSION_UNSUPPORTED
    NO_SPACE = _m.MAV_MISSION_NO_SPACE
    INVALID = _m.MAV_MISSION_INVALID
    INVALID_PARAM1 = _m.MAV_MISSION_INVALID_PARAM1
    INVALID_PARAM2 = _m.MAV_MISSION_INVALID_PARAM2
    INVALID_PARAM3 = _m.MAV_MISSION_INVALID_PARAM3
    INVALID_PARAM4 = _m.MAV_MISSION_INVALID_PARAM4
    INVALID_PARAM5_X = _m.MAV_MISSION_INVALID_PARAM5_X
    INVALID_PARAM6_Y = _m.MAV_MISSION_INVALID_PARAM6_Y
    INVALID_PARAM7 = _m.MAV_MISSION_INVALID_PARAM7
    INVALID_SEQUENCE = _m.MAV_MISSION_INVALID_SEQUENCE
    DENIED = _m.MAV_MISSION_DENIED
    OPERATION_CANCELLED = _m.MAV_MISSION_OPERATION_CANCELLED


class CommandResult(IntEnum):
    """``MAV_RESULT`` (COMMAND_ACK.result)."""

    ACCEPTED = _m.MAV_RESULT_ACCEPTED
    TEMPORARILY_REJECTED = _m.MAV_RESULT_TEMPORARILY_REJECTED
    DENIED = _m.MAV_RESULT_DENIED
    UNSUPPORTED = _m.MAV_RESULT_UNSUPPORTED
    FAILED = _m.MAV_RESULT_FAILED
    IN_PROGRESS = _m.MAV_RESULT_IN_PROGRESS
    CANCELLED = 6  # MAV_RESULT_CANCELLED (common.xml): newer than the pinned pymavlink dialect
    COMMAND_LONG_ONLY = _m.MAV_RESULT_COMMAND_LONG_ONLY
    COMMAND_INT_ONLY = _m.MAV_RESULT_COMMAND_INT_ONLY


class LandedState(IntEnum):
    """``MAV_LANDED_STATE``, as sent in EXTENDED_SYS_STATE."""

    UNDEFINED = _m.MAV_LANDED_STATE_UNDEFINED
    ON_GROUND = _m.MAV_LANDED_STATE_ON_GROUND
    IN_AIR = _m.MAV_LANDED_STATE_IN_AIR
    TAKEOFF = _m.MAV_LANDED_STATE_TAKEOFF
    LANDING = _m.MAV_LANDED_STATE_LANDING


class Autopilot(IntEnum):
    """``MAV_AUTOPILOT`` of a HEARTBEAT (the ones swarmplan tells apart)."""

    GENERIC = _m.MAV_AUTOPILOT_GENERIC
    ARDUPILOTMEGA = _m.MAV_AUTOPILOT_ARDUPILOTMEGA
    INVALID = _m.MAV_AUTOPILOT_INVALID
    PX4 = _m.MAV_AUTOPILOT_PX4


class BaseModeFlag(IntFlag):
    """``MAV_MODE_FLAG`` bits of HEARTBEAT.base_mode."""

    CUSTOM_MODE_ENABLED = _m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    TEST_ENABLED = _m.MAV_MODE_FLAG_TEST_ENABLED
    AUTO_ENABLED = _m.MAV_MODE_FLAG_AUTO_ENABLED
    GUIDED_ENABLED = _m.MAV_MODE_FLAG_GUIDED_ENABLED
    STABILIZE_ENABLED = _m.MAV_MODE_FLAG_STABILIZE_ENABLED
    HIL_ENABLED = _m.MAV_MODE_FLAG_HIL_ENABLED
    MANUAL_INPUT_ENABLED = _m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    SAFETY_ARMED = _m.MAV_MODE_FLAG_SAFETY_ARMED


class Px4MainMode(IntEnum):
    """PX4 ``custom_mode`` main modes (bits 16-23 of HEARTBEAT.custom_mode;
    ``px4_custom_mode.h``: no MAVLink dialect defines them)."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7


class Px4AutoSubMode(IntEnum):
    """PX4 AUTO sub modes (bits 24-31 of HEARTBEAT.custom_mode; ``px4_custom_mode.h``)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


class CopterMode(IntEnum):
    """ArduCopter's ``custom_mode`` numbers (``COPTER_MODE``, ardupilotmega dialect)."""

    STABILIZE = _apm.COPTER_MODE_STABILIZE
    ALT_HOLD = _apm.COPTER_MODE_ALT_HOLD
    AUTO = _apm.COPTER_MODE_AUTO
    GUIDED = _apm.COPTER_MODE_GUIDED
    LOITER = _apm.COPTER_MODE_LOITER
    RTL = _apm.COPTER_MODE_RTL
    LAND = _apm.COPTER_MODE_LAND
    POSHOLD = _apm.COPTER_MODE_POSHOLD
    BRAKE = _apm.COPTER_MODE_BRAKE
    SMART_RTL = _apm.COPTER_MODE_SMART_RTL


class FirmwareError(SwarmplanError, ValueError):
    """A firmware name that is neither ``px4`` nor ``ardupilot``."""


class Firmware(StrEnum):
    """The flight stack: it decides what mission seq 0 means, the mode numbers and the
    emulator's personality (:mod:`sim.emulator.firmware`)."""

    PX4 = "px4"
    ARDUPILOT = "ardupilot"

    @property
    def autopilot_id(self) -> Autopilot:
        """``MAV_AUTOPILOT`` of the firmware (QGC ``firmwareType``)."""
        return Autopilot.PX4 if self is Firmware.PX4 else Autopilot.ARDUPILOTMEGA

    @classmethod
    def from_autopilot(cls, autopilot: int) -> Firmware | None:
        """The firmware of a HEARTBEAT's ``autopilot``; ``None`` for any other autopilot."""
        if autopilot == Autopilot.PX4:
            return cls.PX4
        if autopilot == Autopilot.ARDUPILOTMEGA:
            return cls.ARDUPILOT
        return None

    @classmethod
    def parse(cls, value: str | Firmware) -> Firmware:
        """``value`` as a :class:`Firmware`, case-insensitive; :class:`FirmwareError` names
        the choices."""
        if isinstance(value, Firmware):
            return value
        try:
            return cls(str(value).lower())
        except ValueError:
            raise FirmwareError(f"firmware {value!r} is unknown; use px4 or ardupilot") from None


class FlightMode(StrEnum):
    """Firmware-neutral flight mode, the same on both sides of the link.

    The emulator flies TAKEOFF, HOLD, MISSION, RTL, LAND and (ArduCopter) GUIDED; the ground
    station decodes every mode below from a HEARTBEAT (:func:`decode_mode`).
    """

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


#: FlightMode -> PX4's (main, sub)
PX4_MODES: dict[FlightMode, tuple[int, int]] = {
    FlightMode.MANUAL: (Px4MainMode.MANUAL, 0),
    FlightMode.ALTITUDE: (Px4MainMode.ALTCTL, 0),
    FlightMode.POSITION: (Px4MainMode.POSCTL, 0),
    FlightMode.READY: (Px4MainMode.AUTO, Px4AutoSubMode.READY),
    FlightMode.TAKEOFF: (Px4MainMode.AUTO, Px4AutoSubMode.TAKEOFF),
    FlightMode.HOLD: (Px4MainMode.AUTO, Px4AutoSubMode.LOITER),
    FlightMode.MISSION: (Px4MainMode.AUTO, Px4AutoSubMode.MISSION),
    FlightMode.RTL: (Px4MainMode.AUTO, Px4AutoSubMode.RTL),
    FlightMode.LAND: (Px4MainMode.AUTO, Px4AutoSubMode.LAND),
    FlightMode.GUIDED: (Px4MainMode.OFFBOARD, 0),
    FlightMode.STABILIZED: (Px4MainMode.STABILIZED, 0),
}
_PX4_BY_CODE = {v: k for k, v in PX4_MODES.items()}

#: FlightMode -> ArduCopter mode number
ARDUCOPTER_MODES: dict[FlightMode, int] = {
    FlightMode.STABILIZED: CopterMode.STABILIZE,
    FlightMode.ALTITUDE: CopterMode.ALT_HOLD,
    FlightMode.MISSION: CopterMode.AUTO,
    FlightMode.GUIDED: CopterMode.GUIDED,
    FlightMode.HOLD: CopterMode.LOITER,
    FlightMode.RTL: CopterMode.RTL,
    FlightMode.LAND: CopterMode.LAND,
    FlightMode.POSITION: CopterMode.POSHOLD,
}
_APM_BY_CODE: dict[int, FlightMode] = {v: k for k, v in ARDUCOPTER_MODES.items()}
_APM_BY_CODE[CopterMode.SMART_RTL] = FlightMode.RTL


def px4_custom_mode(mode: FlightMode) -> int:
    """HEARTBEAT.custom_mode as PX4 packs ``mode``: ``sub << 24 | main << 16``."""
    main, sub = PX4_MODES[mode]
    return (int(sub) << 24) | (int(main) << 16)


def decode_mode(firmware: Firmware | None, base_mode: int, custom_mode: int) -> FlightMode:
    """The :class:`FlightMode` of a HEARTBEAT (``UNKNOWN`` without a custom mode or firmware)."""
    if not base_mode & BaseModeFlag.CUSTOM_MODE_ENABLED or firmware is None:
        return FlightMode.UNKNOWN
    if firmware is Firmware.PX4:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        return _PX4_BY_CODE.get((main, sub if main == Px4MainMode.AUTO else 0), FlightMode.UNKNOWN)
    return _APM_BY_CODE.get(custom_mode, FlightMode.UNKNOWN)


def set_mode_params(firmware: Firmware, mode: FlightMode) -> tuple[float, float, float]:
    """(p1, p2, p3) of DO_SET_MODE for ``mode``; raises ``KeyError`` if the firmware lacks it."""
    if firmware is Firmware.PX4:
        main, sub = PX4_MODES[mode]
        return (float(BaseModeFlag.CUSTOM_MODE_ENABLED), float(main), float(sub))
    return (float(BaseModeFlag.CUSTOM_MODE_ENABLED), float(ARDUCOPTER_MODES[mode]), 0.0)
