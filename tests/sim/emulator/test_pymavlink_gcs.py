"""pymavlink ``mavutil`` as the ground station: heartbeat, 25-item mission up and down, arm,
start, every item reached, RTL, land; plus commands, streams and target_system."""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil

from sim.emulator import EmulatorSwarm, FlightMode, MissionEndAction
from sim.emulator.testing import HOME, M, waypoints
from sim.mavlink_enums import PX4_MODES, px4_custom_mode

pytestmark = pytest.mark.timeout(60)


@pytest.fixture
def link():
    conn = mavutil.mavlink_connection(
        "udpin:127.0.0.1:0", source_system=255, source_component=190, dialect="common"
    )
    yield conn
    conn.close()


def _recv(conn, mtype, *, sysid: int, timeout_s: float = 3.0, cond=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(
            type=mtype, blocking=True, timeout=max(0.01, deadline - time.monotonic())
        )
        if msg is not None and msg.get_srcSystem() == sysid and (cond is None or cond(msg)):
            return msg
    return None


def _upload(conn, sysid: int, items: list[dict]) -> int | None:
    conn.mav.mission_count_send(sysid, 1, len(items), 0)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        msg = _recv(
            conn,
            ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
            sysid=sysid,
            timeout_s=2.0,
        )
        assert msg is not None, "vehicle stopped asking for items"
        if msg.get_type() == "MISSION_ACK":
            return msg.type
        conn.mav.mission_item_int_send(sysid, 1, msg.seq, **items[msg.seq], mission_type=0)
    return None


def _download(conn, sysid: int) -> list:
    conn.mav.mission_request_list_send(sysid, 1, 0)
    count = _recv(conn, "MISSION_COUNT", sysid=sysid)
    assert count is not None
    out = []
    for seq in range(count.count):
        conn.mav.mission_request_int_send(sysid, 1, seq, 0)
        item = _recv(conn, "MISSION_ITEM_INT", sysid=sysid, cond=lambda m, s=seq: m.seq == s)
        assert item is not None, f"item {seq} never came"
        out.append(item)
    conn.mav.mission_ack_send(sysid, 1, M.MAV_MISSION_ACCEPTED, 0)
    return out


def _command(conn, sysid: int, command: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, command, 0, *p)
    ack = _recv(conn, "COMMAND_ACK", sysid=sysid, cond=lambda m: m.command == command)
    assert ack is not None, f"no COMMAND_ACK for {command}"
    return ack.result


def test_full_mission_with_mavutil(link) -> None:
    port = link.port.getsockname()[1]
    with EmulatorSwarm(
        3,
        base_port=0,
        gcs_port=port,
        speedup=60.0,
        home_lat_lon=HOME,
        gcs_timeout_s=None,
        mission_end_action=MissionEndAction.RTL,
    ) as swarm:
        hb = link.wait_heartbeat(timeout=3)
        assert hb is not None
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.system_status == M.MAV_STATE_STANDBY
        sysid = 2
        items = waypoints(25)
        assert _upload(link, sysid, items) == M.MAV_MISSION_ACCEPTED
        down = _download(link, sysid)
        assert [(d.seq, d.frame, d.command, d.x, d.y, d.z, d.param1, d.param2) for d in down] == [
            (i, it["frame"], it["command"], it["x"], it["y"], it["z"], it["param1"], it["param2"])
            for i, it in enumerate(items)
        ]
        # the other vehicles never saw it (target_system honoured on a shared GCS link)
        assert (
            swarm.vehicle_state(1).mission_items == ()
            and swarm.vehicle_state(3).mission_items == ()
        )

        assert _command(link, sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        hb = _recv(
            link,
            "HEARTBEAT",
            sysid=sysid,
            cond=lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
        )
        assert hb is not None
        assert (
            _command(link, sysid, M.MAV_CMD_MISSION_START, 0, len(items) - 1)
            == M.MAV_RESULT_ACCEPTED
        )
        reached: list[int] = []
        modes: set[str] = set()
        deadline = time.monotonic() + 20
        while len(reached) < len(items) and time.monotonic() < deadline:
            msg = _recv(link, ["MISSION_ITEM_REACHED", "HEARTBEAT"], sysid=sysid, timeout_s=2.0)
            if msg is not None and msg.get_type() == "HEARTBEAT":
                modes.add(mavutil.mode_string_v10(msg))  # mavutil's own PX4 mode decoding
            elif msg is not None:
                reached.append(msg.seq)
        assert reached == list(range(25))
        assert "MISSION" in modes
        hb = _recv(
            link,
            "HEARTBEAT",
            sysid=sysid,
            cond=lambda m: m.custom_mode == px4_custom_mode(FlightMode.RTL),
        )
        assert hb is not None, "no RTL after the mission (mission_end_action rtl)"
        assert mavutil.mode_string_v10(hb) == "RTL"
        assert _command(link, sysid, M.MAV_CMD_NAV_RETURN_TO_LAUNCH) == M.MAV_RESULT_ACCEPTED
        ext = _recv(
            link,
            "EXTENDED_SYS_STATE",
            sysid=sysid,
            timeout_s=15,
            cond=lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND,
        )
        assert ext is not None
        snap = swarm.vehicle_state(sysid)
        assert snap.landed and not snap.armed
        assert snap.reached_seqs == tuple(range(25))
        assert math.isclose(snap.lat_deg, snap.home_lat_deg, abs_tol=1e-6)
        assert math.isclose(snap.lon_deg, snap.home_lon_deg, abs_tol=1e-6)
        assert 0 < snap.battery_fraction < 1


def test_takeoff_modes_streams_and_unsupported(gcs, make_swarm) -> None:
    swarm = make_swarm(2, gcs_timeout_s=None)
    assert (
        gcs.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 15)
        == M.MAV_RESULT_DENIED
    )  # disarmed
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert (
        gcs.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 15)
        == M.MAV_RESULT_ACCEPTED
    )
    snap = swarm.wait_until(
        1, lambda s: s.mode is FlightMode.HOLD and s.relative_altitude_m > 14.5, timeout_s=5
    )
    assert snap.armed and not snap.landed
    # DO_SET_MODE with PX4 custom modes
    hold = PX4_MODES[FlightMode.HOLD]
    assert gcs.command(1, M.MAV_CMD_DO_SET_MODE, 1, hold[0], hold[1]) == M.MAV_RESULT_ACCEPTED
    mission = PX4_MODES[FlightMode.MISSION]
    assert (
        gcs.command(1, M.MAV_CMD_DO_SET_MODE, 1, mission[0], mission[1]) == M.MAV_RESULT_DENIED
    )  # no mission
    assert (
        gcs.command(1, M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_DENIED
    )  # offboard: not emulated
    assert gcs.command(1, 31337) == M.MAV_RESULT_UNSUPPORTED
    # disarm in the air needs the force magic
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0) == M.MAV_RESULT_DENIED
    land = PX4_MODES[FlightMode.LAND]
    assert gcs.command(1, M.MAV_CMD_DO_SET_MODE, 1, land[0], land[1]) == M.MAV_RESULT_ACCEPTED
    swarm.wait_until(1, lambda s: s.landed and not s.armed, timeout_s=5)
    # vehicle 2 untouched by all of this
    assert not swarm.vehicle_state(2).armed
    # AUTOPILOT_VERSION on request, and the two ways MAVSDK asks
    assert gcs.command(1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == M.MAV_RESULT_ACCEPTED
    av = gcs.recv("AUTOPILOT_VERSION", sysid=1)
    assert av is not None and av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert (
        gcs.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        == M.MAV_RESULT_ACCEPTED
    )
    assert gcs.recv("AUTOPILOT_VERSION", sysid=1) is not None
    assert gcs.command(1, M.MAV_CMD_REQUEST_MESSAGE, 9999) == M.MAV_RESULT_UNSUPPORTED
    # SET_MESSAGE_INTERVAL: VFR_HUD is off by default, 20 Hz on request
    assert (
        gcs.command(1, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 50_000)
        == M.MAV_RESULT_ACCEPTED
    )
    gcs.drain(0.05)
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 0.5:
        if gcs.recv("VFR_HUD", sysid=1, timeout_s=0.5) is not None:
            n += 1
    assert 6 <= n <= 14, n
    for name in (
        "GLOBAL_POSITION_INT",
        "SYS_STATUS",
        "BATTERY_STATUS",
        "GPS_RAW_INT",
        "HOME_POSITION",
        "EXTENDED_SYS_STATE",
    ):
        assert gcs.recv(name, sysid=2, timeout_s=2.5) is not None, name


def test_legacy_mission_protocol_and_download_without_final_ack(gcs, make_swarm) -> None:
    swarm = make_swarm(1, vehicle_options={"legacy_mission_requests": True})
    items = waypoints(4)
    assert gcs.upload(1, items) == M.MAV_MISSION_ACCEPTED  # answered with legacy MISSION_ITEM
    down = gcs.download(1, legacy=True, final_ack=False)  # MAVProxy's `wp list`: no final ACK
    assert down is not None and len(down) == 4
    for d, it in zip(down, items, strict=True):
        assert (
            abs(d.x - it["x"] / 1e7) < 2e-6 and abs(d.y - it["y"] / 1e7) < 2e-6
        )  # float32 degrees
    # nothing hangs: the next upload (INT items this time) and download work at once
    items2 = waypoints(6, hold_s=1.0)
    assert gcs.upload(1, items2, reply_int=True) == M.MAV_MISSION_ACCEPTED  # ArduPilot-style mix
    down2 = gcs.download(1)
    assert [d.x for d in down2] == [it["x"] for it in items2]
    assert len(swarm.vehicle_state(1).mission_items) == 6


def test_parameters_list_read_set(gcs, make_swarm) -> None:
    swarm = make_swarm(1, gcs_timeout_s=None)
    gcs.send(1, gcs.mav.param_request_list_encode(1, 1))
    values = {}
    deadline = time.monotonic() + 3
    while time.monotonic() < deadline:
        pv = gcs.recv("PARAM_VALUE", sysid=1, timeout_s=0.5)
        if pv is None:
            break
        values[pv.param_id] = (pv.param_value, pv.param_index, pv.param_count)
    assert {"MIS_TAKEOFF_ALT", "NAV_ACC_RAD", "MPC_XY_CRUISE", "COM_DL_LOSS_T"} <= set(values)
    assert {v[2] for v in values.values()} == {len(values)}
    assert values["MPC_XY_CRUISE"][0] == pytest.approx(10.0)  # the scenario's V
    gcs.send(1, gcs.mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 25.0, M.MAV_PARAM_TYPE_REAL32))
    echo = gcs.recv("PARAM_VALUE", sysid=1, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT")
    assert echo is not None and echo.param_value == pytest.approx(25.0)
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    nan = math.nan
    assert (
        gcs.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, nan, nan, nan, nan) == M.MAV_RESULT_ACCEPTED
    )
    snap = swarm.wait_until(
        1, lambda s: s.mode is FlightMode.HOLD and s.relative_altitude_m > 24.5, timeout_s=5
    )
    assert snap.relative_altitude_m == pytest.approx(25.0, abs=0.5)
    gcs.send(1, gcs.mav.param_set_encode(1, 1, b"MPC_XY_CRUISE", 4.0, M.MAV_PARAM_TYPE_REAL32))
    assert (
        gcs.recv("PARAM_VALUE", sysid=1, cond=lambda m: m.param_id == "MPC_XY_CRUISE") is not None
    )
    assert swarm.vehicle_state(1).armed
    gcs.send(1, gcs.mav.param_request_read_encode(1, 1, b"NAV_ACC_RAD", -1))
    pv = gcs.recv("PARAM_VALUE", sysid=1, cond=lambda m: m.param_id == "NAV_ACC_RAD")
    assert pv is not None and pv.param_value == pytest.approx(2.0)
