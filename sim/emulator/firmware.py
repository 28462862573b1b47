"""Firmware personalities of the emulated vehicle: what differs between PX4 and ArduCopter.

The flight logic (:mod:`sim.emulator.vehicle`) is one; a :class:`Personality` decides the parts
where the two autopilots disagree, as observed on their SITL builds (/work/shared/MAVLINK.md):

========================  ==================================  ====================================
                          PX4 (``px4``)                       ArduCopter (``ardupilot``)
========================  ==================================  ====================================
HEARTBEAT                 autopilot 12, ``sub << 24 | main     autopilot 3, the copter mode number
                          << 16``                             (AUTO 3, GUIDED 4, LOITER 5, RTL 6,
                                                              LAND 9)
first item flown          seq 0                               seq 1 (seq 0 is home)
mission replaced while    restarts from its first item        "Auto mission changed, restarted
flying it                                                     command": re-reads the command at
                                                              its *current index* of the new
                                                              mission; earlier items never flown
MISSION_START while the   restarts the mission                accepted and ignored
mission runs
mission end (no RTL or    loiters (AUTO.LOITER)               hovers in AUTO, mission complete
LAND item)
arming before the         denied, "Preflight Fail: ..."       ``MAV_RESULT_FAILED``, "PreArm: Need
estimator is ready                                            Position Estimate"
position before the       no GLOBAL_POSITION_INT              GLOBAL_POSITION_INT at 0, 0
estimator is ready
mission item requests     MISSION_REQUEST_INT                 legacy MISSION_REQUEST
MISSION_START just after  ``DENIED``, "Mission start denied!  accepted
an upload                 No valid mission", until its
                          mission check is done
(``mission_check_s``)
the mission's RTL item    AUTO.RTL; after landing and         flown in AUTO ("Mission: N RTL"),
                          disarming the mode is AUTO.MISSION  which it keeps on the ground
                          again; no MISSION_ITEM_REACHED of   after landing; no
                          the item                            MISSION_ITEM_REACHED of the item
MISSION_CURRENT's         0 (unknown)                         filled; COMPLETE once the final
mission_state                                                 RTL has landed
an item outside a         "IGN MISSION_ITEM: No transfer"     ignored
transfer (not the last    and MISSION_ACK ``ERROR``
item of the one just
done)
========================  ==================================  ====================================

The PX4 rows below the item requests are what PX4 v1.16 SITL (SIH) did with the service's
missions (docs/autopilots.md).
"""

from __future__ import annotations

from dataclasses import dataclass

from sim.config import Scenario, parse_scenario
from sim.emulator.types import MissionEndAction
from sim.mavlink_enums import (
    PX4_MODES,
    Autopilot,
    CommandResult,
    CopterMode,
    Firmware,
    FlightMode,
    Px4MainMode,
    px4_custom_mode,
)
from sim.model import SystemModel

__all__ = [
    "Personality",
    "PX4",
    "ARDUPILOT",
    "PERSONALITIES",
    "personality",
    "calibrated_scenario",
]

_AP_TO_MODE: dict[int, FlightMode] = {
    CopterMode.AUTO: FlightMode.MISSION,
    CopterMode.GUIDED: FlightMode.GUIDED,
    CopterMode.LOITER: FlightMode.HOLD,
    CopterMode.POSHOLD: FlightMode.HOLD,
    CopterMode.BRAKE: FlightMode.HOLD,
    CopterMode.ALT_HOLD: FlightMode.HOLD,
    CopterMode.RTL: FlightMode.RTL,
    CopterMode.LAND: FlightMode.LAND,
}
_MODE_TO_AP = {
    FlightMode.MISSION: CopterMode.AUTO,
    FlightMode.GUIDED: CopterMode.GUIDED,
    FlightMode.TAKEOFF: CopterMode.GUIDED,  # ArduCopter takes off in GUIDED
    FlightMode.HOLD: CopterMode.LOITER,
    FlightMode.RTL: CopterMode.RTL,
    FlightMode.LAND: CopterMode.LAND,
}


#: PX4 parameter -> (ArduCopter parameter, factor from PX4's unit to ArduCopter's)
_AP_PARAMS: dict[str, tuple[str | None, float]] = {
    "MAV_SYS_ID": ("MAV_SYSID", 1.0),  # SYSID_THISMAV before ArduPilot 4.7
    "MIS_TAKEOFF_ALT": ("PILOT_TKOFF_ALT", 100.0),  # cm
    "NAV_ACC_RAD": ("WPNAV_RADIUS", 100.0),  # cm
    "MPC_XY_CRUISE": ("WPNAV_SPEED", 100.0),  # cm/s
    "MPC_Z_VEL_MAX_UP": ("WPNAV_SPEED_UP", 100.0),  # cm/s
    "MPC_ACC_HOR": ("WPNAV_ACCEL", 100.0),  # cm/s/s
    "RTL_RETURN_ALT": ("RTL_ALT", 100.0),  # cm
    "COM_DL_LOSS_T": ("FS_GCS_TIMEOUT", 1.0),  # s
}


@dataclass(frozen=True)
class Personality:
    """What one firmware does where the autopilots differ (see the module docstring).

    :param name: ``px4`` or ``ardupilot`` (the ``--firmware`` value).
    :param autopilot: HEARTBEAT ``MAV_AUTOPILOT``.
    :param first_seq: seq of the first item flown.
    :param keeps_index_on_mission_change: re-read the command at the current index of a mission
        replaced in flight (ArduCopter) instead of starting the new one from its first item.
    :param mission_start_ignored_while_running: MISSION_START does nothing while a mission runs.
    :param mission_end: what the vehicle does after the last item if that item did not bring
        it down (ArduCopter hovers in AUTO: ``HOLD`` of the sequencer with the mode kept).
    :param hovers_in_auto: at the mission's end the mode stays MISSION (AUTO).
    :param legacy_mission_requests: ask for items with MISSION_REQUEST.
    :param not_ready_result: COMMAND_ACK result of an arm refused for want of a position.
    :param not_ready_text: its STATUSTEXT.
    :param position_before_ready: GLOBAL_POSITION_INT is sent (at lat 0, lon 0) before the
        estimator is ready; else it is not sent at all.
    :param mission_check_s: simulated seconds after an upload's MISSION_ACK during which
        MISSION_START is refused (PX4 checks a new mission before it takes it as valid; SITL at
        speed factor 3 refused it for about 0.3 s of wall time).
    :param rtl_item_in_auto: a NAV_RETURN_TO_LAUNCH item is flown in AUTO (ArduCopter); else
        the vehicle switches to its RTL mode (PX4's AUTO.RTL). Neither reports the item with
        MISSION_ITEM_REACHED.
    :param mission_mode_after_rtl_landing: after the mission's own RTL item ends on the ground
        and disarmed, the mode shown is MISSION again (PX4's AUTO.MISSION; SITL did so after
        RTLs the ground station commanded at the mission's end too, which the emulator leaves
        in RTL).
    :param warns_item_outside_transfer: an item that arrives outside a transfer is answered
        with STATUSTEXT "IGN MISSION_ITEM: No transfer" and MISSION_ACK ``ERROR`` (PX4).
    :param reports_mission_state: MISSION_CURRENT carries mission_state and mission_mode (PX4
        v1.16 SITL sent 0, unknown, for both throughout its missions).
    :param cruise_m_s: :param accel_m_s2: :param climb_m_s: :param acceptance_radius_m: the
        firmware's default waypoint speed, horizontal acceleration, climb rate and waypoint
        acceptance radius (``kinematics="firmware"``). ArduCopter: WPNAV_SPEED 1000 cm/s,
        WPNAV_ACCEL 250 cm/s/s, WPNAV_SPEED_UP 250 cm/s, WPNAV_RADIUS 200 cm
        (``libraries/AC_WPNav/AC_WPNav.cpp``, ``AC_WPNav.h``); PX4: MPC_XY_CRUISE 5 m/s,
        MPC_ACC_HOR 3 m/s/s, MPC_Z_VEL_MAX_UP 3 m/s, NAV_ACC_RAD 10 m (``mc_pos_control`` and
        ``navigator`` parameter files).
    """

    name: Firmware
    autopilot: Autopilot
    first_seq: int
    keeps_index_on_mission_change: bool
    mission_start_ignored_while_running: bool
    mission_end: MissionEndAction
    hovers_in_auto: bool
    legacy_mission_requests: bool
    not_ready_result: CommandResult
    not_ready_text: str
    position_before_ready: bool
    mission_check_s: float
    rtl_item_in_auto: bool
    mission_mode_after_rtl_landing: bool
    warns_item_outside_transfer: bool
    reports_mission_state: bool
    cruise_m_s: float
    accel_m_s2: float
    climb_m_s: float
    acceptance_radius_m: float

    def wire_param(self, name: str) -> tuple[str | None, float]:
        """The firmware's name of the emulator's parameter ``name`` (PX4's) and the factor from
        PX4's unit to the firmware's; ``(None, 1)``: the firmware has no such parameter."""
        if self.autopilot != Autopilot.ARDUPILOTMEGA:
            return name, 1.0
        return _AP_PARAMS.get(name, (None, 1.0))

    def custom_mode(self, mode: FlightMode) -> int:
        """HEARTBEAT.custom_mode of ``mode``."""
        if self.autopilot == Autopilot.ARDUPILOTMEGA:
            return _MODE_TO_AP[mode]
        if mode is FlightMode.GUIDED:
            return px4_custom_mode(FlightMode.HOLD)
        return px4_custom_mode(mode)

    def mode_of(self, custom: int, sub: int = 0) -> FlightMode | None:
        """The mode a DO_SET_MODE (p2 = ``custom``, p3 = ``sub``) or SET_MODE asks for;
        ``None`` where the emulator has none."""
        if self.autopilot == Autopilot.ARDUPILOTMEGA:
            return _AP_TO_MODE.get(custom)
        return _px4_flown_mode(custom, sub)


def _px4_flown_mode(main: int, sub: int) -> FlightMode | None:
    """The mode the emulator flies for a PX4 (main, sub) pair; ``None`` where it has none.

    POSCTL and ALTCTL (manual position/altitude hold) are flown as HOLD; OFFBOARD (GUIDED)
    needs setpoints the emulator does not take.
    """
    if main in (Px4MainMode.POSCTL, Px4MainMode.ALTCTL):
        return FlightMode.HOLD
    for mode in _PX4_FLOWN:
        m, s = PX4_MODES[mode]
        if (int(m), int(s)) == (main, sub):
            return mode
    return None


#: the modes the emulator flies on PX4 (DO_SET_MODE to any other is refused)
_PX4_FLOWN = (
    FlightMode.TAKEOFF,
    FlightMode.HOLD,
    FlightMode.MISSION,
    FlightMode.RTL,
    FlightMode.LAND,
)


PX4 = Personality(
    name=Firmware.PX4,
    autopilot=Autopilot.PX4,
    first_seq=0,
    keeps_index_on_mission_change=False,
    mission_start_ignored_while_running=False,
    mission_end=MissionEndAction.HOLD,
    hovers_in_auto=False,
    legacy_mission_requests=False,
    not_ready_result=CommandResult.DENIED,
    not_ready_text="Preflight Fail: no global position estimate",
    position_before_ready=False,
    mission_check_s=0.5,
    rtl_item_in_auto=False,
    mission_mode_after_rtl_landing=True,
    warns_item_outside_transfer=True,
    reports_mission_state=False,
    cruise_m_s=5.0,
    accel_m_s2=3.0,
    climb_m_s=3.0,
    acceptance_radius_m=10.0,
)
ARDUPILOT = Personality(
    name=Firmware.ARDUPILOT,
    autopilot=Autopilot.ARDUPILOTMEGA,
    first_seq=1,
    keeps_index_on_mission_change=True,
    mission_start_ignored_while_running=True,
    mission_end=MissionEndAction.HOLD,
    hovers_in_auto=True,
    legacy_mission_requests=True,
    not_ready_result=CommandResult.FAILED,
    not_ready_text="PreArm: Need Position Estimate",
    position_before_ready=True,
    mission_check_s=0.0,
    rtl_item_in_auto=True,
    mission_mode_after_rtl_landing=False,
    warns_item_outside_transfer=False,
    reports_mission_state=True,
    cruise_m_s=10.0,
    accel_m_s2=2.5,
    climb_m_s=2.5,
    acceptance_radius_m=2.0,
)
PERSONALITIES: dict[Firmware, Personality] = {p.name: p for p in (PX4, ARDUPILOT)}


def personality(name: str | Firmware) -> Personality:
    """The personality of firmware ``name`` (case-insensitive); raises
    :class:`~sim.mavlink_enums.FirmwareError` (a ``ValueError``) naming the choices."""
    return PERSONALITIES[Firmware.parse(name)]


def calibrated_scenario(scenario: Scenario, firmware: Firmware | str) -> Scenario:
    """``scenario`` with the completion-time model of a copter flying ``firmware``'s defaults:
    ``uav.speed_m_s`` its waypoint speed and ``uav.kinematics`` = ``copter`` with its
    acceleration, climb rate and acceptance radius -- what the emulator flies with
    ``kinematics="firmware"``, so that the planners' predicted mission time is the flown one
    (docs/model.md). Raises ``ValueError`` for an unknown firmware and
    :class:`~sim.errors.ScenarioError` where the climb leaves no time (T_max)."""
    fw = personality(firmware)
    data = scenario.model_dump(mode="json")
    data["uav"]["speed_m_s"] = fw.cruise_m_s
    data["uav"]["kinematics"] = {
        "model": "copter",
        "accel_m_s2": fw.accel_m_s2,
        "climb_m_s": fw.climb_m_s,
        "acceptance_radius_m": fw.acceptance_radius_m,
    }
    out = parse_scenario(data)
    SystemModel.from_scenario(out)  # the climb must leave time within T_max
    return out
