"""The one MAVLink vocabulary: numbers from pymavlink, modes that round-trip, one Firmware."""

import pytest
from pymavlink.dialects.v20 import ardupilotmega as apm
from pymavlink.dialects.v20 import common as m

from sim.errors import SwarmplanError
from sim.mavlink_enums import (
    ARDUCOPTER_MODES,
    PX4_MODES,
    CommandResult,
    CopterMode,
    Firmware,
    FirmwareError,
    FlightMode,
    MavCmd,
    MavFrame,
    MissionResult,
    MissionType,
    decode_mode,
    px4_custom_mode,
    set_mode_params,
)


@pytest.mark.parametrize(
    ("enum", "prefix", "dialect"),
    [
        (MavCmd, "MAV_CMD_", m),
        (MavFrame, "MAV_FRAME_", m),
        (MissionType, "MAV_MISSION_TYPE_", m),
        (MissionResult, "MAV_MISSION_", m),
        (CopterMode, "COPTER_MODE_", apm),
    ],
)
def test_every_member_is_the_dialects_number(enum, prefix, dialect):
    for member in enum:
        assert getattr(dialect, prefix + member.name) == member.value, member


def test_known_numbers_at_the_old_call_sites():
    # the raw numbers the code used to write, now named
    assert MissionResult.INVALID == 5 and MissionResult.OPERATION_CANCELLED == 15
    assert MavCmd.NAV_TAKEOFF == 22 and MavCmd.NAV_WAYPOINT == 16
    assert (MavFrame.GLOBAL_RELATIVE_ALT, MavFrame.GLOBAL_RELATIVE_ALT_INT) == (3, 6)
    assert CommandResult.CANCELLED == 6 and CommandResult.COMMAND_INT_ONLY == 8


@pytest.mark.parametrize("mode", list(PX4_MODES))
def test_px4_modes_round_trip(mode):
    assert decode_mode(Firmware.PX4, 1, px4_custom_mode(mode)) is mode
    p1, main, sub = set_mode_params(Firmware.PX4, mode)
    assert p1 == 1 and (main, sub) == PX4_MODES[mode]


@pytest.mark.parametrize("mode", list(ARDUCOPTER_MODES))
def test_arducopter_modes_round_trip(mode):
    _, number, _ = set_mode_params(Firmware.ARDUPILOT, mode)
    assert decode_mode(Firmware.ARDUPILOT, 1, int(number)) is mode


def test_decode_without_custom_mode_or_firmware_is_unknown():
    assert decode_mode(Firmware.PX4, 0, px4_custom_mode(FlightMode.HOLD)) is FlightMode.UNKNOWN
    assert decode_mode(None, 1, 0) is FlightMode.UNKNOWN
    assert decode_mode(Firmware.ARDUPILOT, 1, CopterMode.SMART_RTL) is FlightMode.RTL


def test_firmware_parse_and_autopilot():
    assert (
        Firmware.parse("PX4") is Firmware.PX4
        and Firmware.parse(Firmware.ARDUPILOT) is Firmware.ARDUPILOT
    )
    assert Firmware.from_autopilot(m.MAV_AUTOPILOT_PX4) is Firmware.PX4
    assert Firmware.from_autopilot(m.MAV_AUTOPILOT_ARDUPILOTMEGA) is Firmware.ARDUPILOT
    assert Firmware.from_autopilot(m.MAV_AUTOPILOT_GENERIC) is None
    assert Firmware.ARDUPILOT.autopilot_id == 3 and Firmware.PX4.autopilot_id == 12
    with pytest.raises(FirmwareError, match="firmware 'inav' is unknown; use px4 or ardupilot"):
        Firmware.parse("inav")
    assert issubclass(FirmwareError, SwarmplanError) and issubclass(FirmwareError, ValueError)
