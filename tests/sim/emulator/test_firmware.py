"""The two firmware personalities over loopback: ArduCopter's mission-change and MISSION_START
semantics, the mission end (hover in AUTO / loiter), and arming refused until the estimator is
ready, with SYS_STATUS, GPS_RAW_INT and GLOBAL_POSITION_INT telling so."""

from __future__ import annotations

import pytest

from sim.emulator.firmware import ARDUPILOT, PX4, personality
from sim.emulator.testing import M, waypoints
from sim.emulator.types import FlightMode
from sim.mavlink_enums import CopterMode

pytestmark = pytest.mark.timeout(90)

_AP_GUIDED = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CopterMode.GUIDED)
_AP_AUTO = (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, CopterMode.AUTO)


def _home_item() -> dict:
    it = waypoints(1)[0]
    it.update(frame=M.MAV_FRAME_GLOBAL, current=0, z=0.0)
    return it


def _ap_mission(n: int, *, spacing_deg: float = 0.0004) -> list[dict]:
    items = [_home_item()] + waypoints(n, spacing_deg=spacing_deg)
    for k, it in enumerate(items):
        it["current"] = int(k == 0)
    return items


def _fly_ap(gcs, sysid: int) -> None:
    assert gcs.command(sysid, M.MAV_CMD_DO_SET_MODE, *_AP_GUIDED) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(sysid, M.MAV_CMD_DO_SET_MODE, *_AP_AUTO) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(sysid, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED


def _current(gcs, sysid: int, cond, timeout_s: float = 20.0):
    return gcs.recv("MISSION_CURRENT", sysid=sysid, timeout_s=timeout_s, cond=cond)


def test_personality_lookup_names_the_choices() -> None:
    assert personality("ArduPilot") is ARDUPILOT and personality("px4") is PX4
    with pytest.raises(ValueError, match="px4"):
        personality("inav")


def test_ardupilot_heartbeat_and_modes(gcs, make_swarm) -> None:
    make_swarm(1, firmware="ardupilot", gcs_timeout_s=None)
    hb = gcs.recv("HEARTBEAT", sysid=1)
    assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert gcs.command(1, M.MAV_CMD_DO_SET_MODE, *_AP_GUIDED) == M.MAV_RESULT_ACCEPTED
    hb = gcs.recv("HEARTBEAT", sysid=1, cond=lambda m: m.custom_mode == CopterMode.GUIDED)
    assert hb is not None
    assert gcs.command(1, M.MAV_CMD_DO_SET_MODE, *_AP_AUTO) == M.MAV_RESULT_DENIED  # no mission
    # CIRCLE (7) is an ArduCopter mode the emulator does not fly
    assert gcs.command(1, M.MAV_CMD_DO_SET_MODE, 1, 7) == M.MAV_RESULT_DENIED


def test_ardupilot_mission_change_restarts_the_command_at_the_current_index(
    gcs, make_swarm
) -> None:
    make_swarm(1, firmware="ardupilot", gcs_timeout_s=None, speedup=20.0)
    assert gcs.upload(1, _ap_mission(8)) == M.MAV_MISSION_ACCEPTED
    _fly_ap(gcs, 1)
    assert _current(gcs, 1, lambda m: m.seq >= 4) is not None
    gcs.drain(0.05)
    # a new mission, uploaded while it flies item >= 4 of the old one
    assert gcs.upload(1, _ap_mission(8, spacing_deg=0.0005)) == M.MAV_MISSION_ACCEPTED
    txt = gcs.recv("STATUSTEXT", sysid=1, cond=lambda m: "Auto mission changed" in m.text)
    assert txt is not None
    cur = _current(gcs, 1, lambda m: True, timeout_s=3.0)
    assert cur is not None and cur.seq >= 4  # it went on from its index: items 1..3 are skipped
    # MISSION_START while the mission runs: accepted, and nothing happens
    assert gcs.command(1, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED
    cur = _current(gcs, 1, lambda m: True, timeout_s=3.0)
    assert cur is not None and cur.seq >= 4
    # setting the current item is what flies the new mission from its first item
    gcs.send(1, gcs.mav.mission_set_current_encode(1, 1, 1))
    assert _current(gcs, 1, lambda m: m.seq == 1, timeout_s=3.0) is not None
    assert (
        gcs.recv("MISSION_ITEM_REACHED", sysid=1, cond=lambda m: m.seq == 1, timeout_s=20)
        is not None
    )


def test_px4_mission_change_starts_the_new_mission_from_its_first_item(gcs, make_swarm) -> None:
    make_swarm(1, firmware="px4", gcs_timeout_s=None, speedup=20.0)
    assert gcs.upload(1, waypoints(8)) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(1, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED
    assert _current(gcs, 1, lambda m: m.seq >= 4) is not None
    assert gcs.upload(1, waypoints(8, spacing_deg=0.0005)) == M.MAV_MISSION_ACCEPTED
    assert _current(gcs, 1, lambda m: m.seq == 0, timeout_s=3.0) is not None


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_mission_end_hovers_in_auto_or_loiters(gcs, make_swarm, firmware) -> None:
    swarm = make_swarm(1, firmware=firmware, gcs_timeout_s=None, speedup=40.0)
    if firmware == "ardupilot":
        assert gcs.upload(1, _ap_mission(3)) == M.MAV_MISSION_ACCEPTED
        _fly_ap(gcs, 1)
    else:
        assert gcs.upload(1, waypoints(3)) == M.MAV_MISSION_ACCEPTED
        assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(1, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED
    if firmware == "ardupilot":
        done = _current(gcs, 1, lambda m: m.mission_state == M.MISSION_STATE_COMPLETE, timeout_s=30)
    else:  # PX4 v1.16 leaves mission_state unknown (0): its AUTO.LOITER tells the end
        loiter = PX4.custom_mode(FlightMode.HOLD)
        done = gcs.recv("HEARTBEAT", sysid=1, timeout_s=30, cond=lambda m: m.custom_mode == loiter)
    assert done is not None
    gcs.drain(0.3)
    s = swarm.vehicle_state(1)
    assert s.armed and s.relative_altitude_m > 20.0  # still up there: nobody brought it home
    want = FlightMode.MISSION if firmware == "ardupilot" else FlightMode.HOLD
    assert s.mode is want


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_arming_refused_until_the_estimator_is_ready(gcs, make_swarm, firmware) -> None:
    # 30 simulated seconds at speedup 10: 3 s of wall time
    make_swarm(1, firmware=firmware, gcs_timeout_s=None, speedup=10.0, estimator_ready_s=30.0)
    fw = personality(firmware)
    st = gcs.recv("SYS_STATUS", sysid=1)
    assert st is not None and not st.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    gps = gcs.recv("GPS_RAW_INT", sysid=1)
    assert gps is not None and gps.fix_type < M.GPS_FIX_TYPE_3D_FIX
    pos = gcs.recv("GLOBAL_POSITION_INT", sysid=1, timeout_s=0.5)
    if firmware == "ardupilot":
        assert pos is not None and pos.lat == 0 and pos.lon == 0
    else:
        assert pos is None
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == fw.not_ready_result
    txt = gcs.recv("STATUSTEXT", sysid=1, cond=lambda m: m.text == fw.not_ready_text)
    assert txt is not None
    st = gcs.recv(
        "SYS_STATUS",
        sysid=1,
        timeout_s=10,
        cond=lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
    )
    assert st is not None
    pos = gcs.recv("GLOBAL_POSITION_INT", sysid=1, cond=lambda m: m.lat != 0)
    assert pos is not None
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def _param(gcs, name: str) -> float | None:
    gcs.send(1, gcs.mav.param_request_read_encode(1, 1, name.encode(), -1))
    pv = gcs.recv("PARAM_VALUE", sysid=1, timeout_s=1.5, cond=lambda m: m.param_id == name)
    return None if pv is None else pv.param_value


def test_parameters_in_each_firmware_s_names_and_units(gcs, make_swarm) -> None:
    make_swarm(1, firmware="ardupilot", kinematics="firmware", gcs_timeout_s=None)
    assert _param(gcs, "WPNAV_SPEED") == pytest.approx(1000.0)  # cm/s
    assert _param(gcs, "WPNAV_ACCEL") == pytest.approx(250.0)  # cm/s/s
    assert _param(gcs, "WPNAV_SPEED_UP") == pytest.approx(250.0)
    assert _param(gcs, "WPNAV_RADIUS") == pytest.approx(200.0)  # cm
    assert _param(gcs, "MAV_SYSID") == 1.0
    assert _param(gcs, "MPC_XY_CRUISE") is None  # not an ArduCopter parameter
    gcs.send(1, gcs.mav.param_set_encode(1, 1, b"WPNAV_SPEED", 500.0, M.MAV_PARAM_TYPE_REAL32))
    assert gcs.recv("PARAM_VALUE", sysid=1, cond=lambda m: m.param_id == "WPNAV_SPEED") is not None
    assert _param(gcs, "WPNAV_SPEED") == pytest.approx(500.0)


def test_px4_kinematics_parameters(gcs, make_swarm) -> None:
    make_swarm(1, firmware="px4", kinematics="firmware", gcs_timeout_s=None)
    assert _param(gcs, "MPC_XY_CRUISE") == pytest.approx(5.0)
    assert _param(gcs, "MPC_ACC_HOR") == pytest.approx(3.0)
    assert _param(gcs, "NAV_ACC_RAD") == pytest.approx(10.0)
    assert _param(gcs, "WPNAV_SPEED") is None


# ---- what PX4 v1.16 and ArduCopter 4.7 SITL did with the service's missions ------------------


def _item_msg(gcs, sysid: int, seq: int, it: dict) -> object:
    return gcs.mav.mission_item_int_encode(
        sysid, 1, seq, it["frame"], it["command"], 0, 1, it["param1"], it["param2"],
        it["param3"], it["param4"], it["x"], it["y"], it["z"], 0,
    )  # fmt: skip


def _text(gcs, sysid: int, words: str, timeout_s: float = 2.0):
    return gcs.recv("STATUSTEXT", sysid=sysid, timeout_s=timeout_s, cond=lambda m: words in m.text)


def test_px4_denies_mission_start_until_its_mission_check_is_done(gcs, make_swarm) -> None:
    make_swarm(1, firmware="px4", gcs_timeout_s=None)
    assert gcs.upload(1, waypoints(3)) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    gcs.drain()
    assert gcs.upload(1, waypoints(3)) == M.MAV_MISSION_ACCEPTED
    gcs.send(1, gcs.mav.command_long_encode(1, 1, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
    ack = gcs.recv("COMMAND_ACK", sysid=1, cond=lambda m: m.command == M.MAV_CMD_MISSION_START)
    assert ack is not None and ack.result == M.MAV_RESULT_DENIED
    assert _text(gcs, 1, "Mission start denied! No valid mission") is not None
    # once checked (PX4.mission_check_s), the same command flies it
    assert gcs.command(1, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED


def test_ardupilot_takes_mission_start_at_once(gcs, make_swarm) -> None:
    make_swarm(1, firmware="ardupilot", gcs_timeout_s=None)
    assert ARDUPILOT.mission_check_s == 0.0 and PX4.mission_check_s > 0.0
    assert gcs.upload(1, _ap_mission(2)) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(1, M.MAV_CMD_DO_SET_MODE, *_AP_GUIDED) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    gcs.send(1, gcs.mav.command_long_encode(1, 1, M.MAV_CMD_MISSION_START, 0, 0, 0, 0, 0, 0, 0, 0))
    ack = gcs.recv("COMMAND_ACK", sysid=1, cond=lambda m: m.command == M.MAV_CMD_MISSION_START)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


def test_px4_answers_an_item_outside_a_transfer_as_px4_does(gcs, make_swarm) -> None:
    make_swarm(1, firmware="px4", gcs_timeout_s=None)
    items = waypoints(3)
    assert gcs.upload(1, items) == M.MAV_MISSION_ACCEPTED
    gcs.drain()
    # the last item again (our ACK was lost): ACCEPTED again, no warning
    gcs.send(1, _item_msg(gcs, 1, 2, items[2]))
    ack = gcs.recv("MISSION_ACK", sysid=1)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    # an earlier item after the transfer ended: PX4's warning and an error ACK
    gcs.send(1, _item_msg(gcs, 1, 0, items[0]))
    ack = gcs.recv("MISSION_ACK", sysid=1)
    assert ack is not None and ack.type == M.MAV_MISSION_ERROR
    assert _text(gcs, 1, "IGN MISSION_ITEM: No transfer") is not None


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_the_missions_final_rtl_as_each_firmware_flies_it(gcs, make_swarm, firmware) -> None:
    make_swarm(1, firmware=firmware, gcs_timeout_s=None, speedup=10.0)
    rtl = dict(waypoints(1)[0], command=M.MAV_CMD_NAV_RETURN_TO_LAUNCH, frame=M.MAV_FRAME_MISSION)
    rtl.update(current=0, x=0, y=0, z=0.0, param2=0.0)
    if firmware == "px4":
        items = waypoints(2) + [rtl]
        assert gcs.upload(1, items) == M.MAV_MISSION_ACCEPTED
        assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(1, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED
        flying_home = personality("px4").custom_mode(FlightMode.RTL)  # AUTO.RTL
        after_landing = personality("px4").custom_mode(FlightMode.MISSION)  # AUTO.MISSION
    else:
        items = _ap_mission(2) + [rtl]
        assert gcs.upload(1, items) == M.MAV_MISSION_ACCEPTED
        _fly_ap(gcs, 1)
        flying_home = after_landing = CopterMode.AUTO  # "Mission: 3 RTL", in AUTO throughout
    last = len(items) - 1
    assert _current(gcs, 1, lambda m: m.seq == last, timeout_s=30) is not None
    hb = gcs.recv(
        "HEARTBEAT", sysid=1, timeout_s=5, cond=lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    )
    assert hb is not None and hb.custom_mode == flying_home
    landed = gcs.recv(
        "HEARTBEAT",
        sysid=1,
        timeout_s=40,
        cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
    )
    assert landed is not None and landed.custom_mode == after_landing
    # neither reports the RTL item with MISSION_ITEM_REACHED
    assert (
        gcs.recv("MISSION_ITEM_REACHED", sysid=1, timeout_s=0.5, cond=lambda m: m.seq == last)
        is None
    )
