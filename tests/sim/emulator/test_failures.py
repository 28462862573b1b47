"""One or more cases of every vehicle-side row of MAVLINK.md's failure table, over loopback."""

from __future__ import annotations

import math
import os
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim.emulator import Fault, FlightMode, LinkDirection, VehiclePhase
from sim.emulator.testing import M, RawGcs, waypoints

pytestmark = pytest.mark.timeout(60)


def _requests(gcs: RawGcs, sysid: int, seq: int, timeout_s: float) -> list:
    """Every MISSION_REQUEST(_INT) for ``seq`` arriving within ``timeout_s`` from now."""
    gcs.pending.clear()
    out = []
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = gcs.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST"), sysid=sysid, timeout_s=left)
        if msg is not None and msg.seq == seq:
            out.append(msg)
    return out


# -- MISSION_COUNT or a request lost ---------------------------------------------------------
def test_lost_item_is_requested_again_and_upload_succeeds(gcs, make_swarm) -> None:
    make_swarm(1, vehicle_options={"mission_item_timeout_s": 0.15})
    items = waypoints(3)
    gcs.send(1, gcs.mav.mission_count_encode(1, 1, 3, 0))
    first = gcs.recv("MISSION_REQUEST_INT", sysid=1, cond=lambda m: m.seq == 0)
    assert first is not None
    # our answer "was lost": say nothing; the vehicle asks again within its item timeout
    again = gcs.recv("MISSION_REQUEST_INT", sysid=1, timeout_s=1.0, cond=lambda m: m.seq == 0)
    assert again is not None
    for seq in range(3):
        if seq:
            assert (
                gcs.recv("MISSION_REQUEST_INT", sysid=1, cond=lambda m, s=seq: m.seq == s)
                is not None
            )
        gcs.send(1, gcs.mav.mission_item_int_encode(1, 1, seq, **items[seq], mission_type=0))
    ack = gcs.recv("MISSION_ACK", sysid=1)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    # no stray timer after success: no more requests
    assert _requests(gcs, 1, 2, 0.6) == []


def test_stalled_upload_times_out_and_keeps_old_mission(gcs, make_swarm) -> None:
    swarm = make_swarm(1, vehicle_options={"mission_item_timeout_s": 0.1, "mission_max_retries": 3})
    old = waypoints(2)
    assert gcs.upload(1, old) == M.MAV_MISSION_ACCEPTED
    gcs.send(1, gcs.mav.mission_count_encode(1, 1, 5, 0))
    req = gcs.recv("MISSION_REQUEST_INT", sysid=1, cond=lambda m: m.seq == 0)
    gcs.send(1, gcs.mav.mission_item_int_encode(1, 1, 0, **waypoints(5)[0], mission_type=0))
    assert req is not None
    # now stall: the vehicle re-asks a bounded number of times, then cancels
    ack = gcs.recv("MISSION_ACK", sysid=1, timeout_s=2.0)
    assert ack is not None and ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    snap = swarm.vehicle_state(1)
    assert [it.x for it in snap.mission_items] == [it["x"] for it in old]
    assert _requests(gcs, 1, 1, 0.4) == []  # gone idle
    assert gcs.upload(1, waypoints(5)) == M.MAV_MISSION_ACCEPTED  # and the next upload works


def test_lost_mission_count_retried_by_gcs(gcs, make_swarm) -> None:
    swarm = make_swarm(1)
    swarm.inject(1, Fault.link_cut(0.4, direction=LinkDirection.UPLINK))
    # the first MISSION_COUNT is lost in the cut; the helper re-sends it (bounded) and succeeds
    assert gcs.upload(1, waypoints(4), timeout_s=5.0) == M.MAV_MISSION_ACCEPTED
    assert swarm.vehicle_state(1).counters.fault_dropped_rx >= 1


# -- duplicate / out-of-order requests -------------------------------------------------------
def test_duplicate_and_out_of_order_items(gcs, make_swarm) -> None:
    swarm = make_swarm(1)
    items = waypoints(4)
    gcs.send(1, gcs.mav.mission_count_encode(1, 1, 4, 0))
    assert gcs.recv("MISSION_REQUEST_INT", sysid=1, cond=lambda m: m.seq == 0) is not None
    gcs.send(1, gcs.mav.mission_item_int_encode(1, 1, 0, **items[0], mission_type=0))
    gcs.send(1, gcs.mav.mission_item_int_encode(1, 1, 0, **items[0], mission_type=0))  # duplicate
    gcs.send(
        1, gcs.mav.mission_item_int_encode(1, 1, 2, **items[2], mission_type=0)
    )  # from the future
    # the vehicle keeps asking for 1 (the item it needs) whatever else arrives
    assert gcs.recv("MISSION_REQUEST_INT", sysid=1, cond=lambda m: m.seq == 1) is not None
    for seq in (1, 2, 3):
        gcs.send(1, gcs.mav.mission_item_int_encode(1, 1, seq, **items[seq], mission_type=0))
        if seq < 3:
            assert (
                gcs.recv("MISSION_REQUEST_INT", sysid=1, cond=lambda m, s=seq + 1: m.seq == s)
                is not None
            )
    ack = gcs.recv("MISSION_ACK", sysid=1)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    assert [it.seq for it in swarm.vehicle_state(1).mission_items] == [0, 1, 2, 3]
    # a duplicate download request is simply answered again
    gcs.send(1, gcs.mav.mission_request_int_encode(1, 1, 2, 0))
    gcs.send(1, gcs.mav.mission_request_int_encode(1, 1, 2, 0))
    assert gcs.recv("MISSION_ITEM_INT", sysid=1, cond=lambda m: m.seq == 2) is not None
    assert gcs.recv("MISSION_ITEM_INT", sysid=1, cond=lambda m: m.seq == 2) is not None


# -- error MISSION_ACK mid-upload; invalid items ----------------------------------------------
def test_error_ack_mid_upload_keeps_old_mission(gcs, make_swarm) -> None:
    swarm = make_swarm(1)
    old = waypoints(3)
    assert gcs.upload(1, old) == M.MAV_MISSION_ACCEPTED
    gcs.send(1, gcs.mav.mission_count_encode(1, 1, 6, 0))
    assert gcs.recv("MISSION_REQUEST_INT", sysid=1, cond=lambda m: m.seq == 0) is not None
    gcs.send(1, gcs.mav.mission_item_int_encode(1, 1, 0, **waypoints(6)[0], mission_type=0))
    assert gcs.recv("MISSION_REQUEST_INT", sysid=1, cond=lambda m: m.seq == 1) is not None
    gcs.send(1, gcs.mav.mission_ack_encode(1, 1, M.MAV_MISSION_OPERATION_CANCELLED, 0))
    assert _requests(gcs, 1, 1, 0.8) == []  # cancelled: no more requests
    assert [it.x for it in swarm.vehicle_state(1).mission_items] == [it["x"] for it in old]
    assert gcs.upload(1, waypoints(6)) == M.MAV_MISSION_ACCEPTED
    assert len(swarm.vehicle_state(1).mission_items) == 6


@pytest.mark.parametrize(
    ("change", "code"),
    [
        ({"x": 91 * 10**7}, M.MAV_MISSION_INVALID_PARAM5_X),
        ({"y": -181 * 10**7}, M.MAV_MISSION_INVALID_PARAM6_Y),
        ({"z": math.nan}, M.MAV_MISSION_INVALID_PARAM7),
        ({"frame": M.MAV_FRAME_LOCAL_NED}, M.MAV_MISSION_UNSUPPORTED_FRAME),
        ({"command": 31000}, M.MAV_MISSION_UNSUPPORTED),
        ({"param1": -5.0}, M.MAV_MISSION_INVALID_PARAM1),
    ],
)
def test_bad_item_rejected_with_its_result_code(gcs, make_swarm, change, code) -> None:
    swarm = make_swarm(1)
    old = waypoints(2)
    assert gcs.upload(1, old) == M.MAV_MISSION_ACCEPTED
    bad = waypoints(4)
    bad[2] = {**bad[2], **change}
    assert gcs.upload(1, bad) == code
    assert [it.x for it in swarm.vehicle_state(1).mission_items] == [it["x"] for it in old]


def test_too_many_items_no_space_and_concurrent_upload_denied(gcs, make_swarm) -> None:
    make_swarm(1)
    gcs.send(1, gcs.mav.mission_count_encode(1, 1, 100_000 % 65536, 0))
    ack = gcs.recv("MISSION_ACK", sysid=1)
    assert ack is not None and ack.type == M.MAV_MISSION_NO_SPACE
    # a second ground station (sysid 254) tries to upload while 255 is uploading
    other = RawGcs(sysid=254)
    try:
        gcs.send(1, gcs.mav.mission_count_encode(1, 1, 3, 0))
        assert gcs.recv("MISSION_REQUEST_INT", sysid=1) is not None
        other.peers[1] = gcs.peers[1]
        other.send(1, other.mav.mission_count_encode(1, 1, 2, 0))
        ack = other.recv("MISSION_ACK", sysid=1, timeout_s=2.0)
        assert ack is not None and ack.type == M.MAV_MISSION_DENIED
    finally:
        other.close()


# -- lossy link end to end ------------------------------------------------------------------
def test_lossy_link_upload_then_download_equal(gcs, make_swarm) -> None:
    swarm = make_swarm(
        1, vehicle_options={"mission_item_timeout_s": 0.1, "mission_max_retries": 20}
    )
    swarm.inject(1, Fault(packet_loss_pct=20, duplicate_pct=20, reorder_pct=20))
    items = waypoints(12)
    ack = None
    for _ in range(5):  # a ground station retries a failed upload a bounded number of times
        ack = gcs.upload(1, items, timeout_s=6.0)
        if ack == M.MAV_MISSION_ACCEPTED:
            break
    assert ack == M.MAV_MISSION_ACCEPTED
    down = gcs.download(1, timeout_s=10.0)
    assert down is not None
    assert [(d.x, d.y, d.z) for d in down] == [(it["x"], it["y"], it["z"]) for it in items]
    c = swarm.vehicle_state(1).counters
    assert c.fault_dropped_rx + c.fault_dropped_tx > 0


# -- GCS heartbeat loss ---------------------------------------------------------------------
def test_gcs_heartbeat_loss_triggers_rtl(gcs, make_swarm) -> None:
    swarm = make_swarm(1, gcs_timeout_s=0.6, speedup=20.0)
    gcs.heartbeat(1)
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert (
        gcs.command(1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 20)
        == M.MAV_RESULT_ACCEPTED
    )
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:  # heartbeats keep it in HOLD
        gcs.heartbeat(1)
        time.sleep(0.2)
    snap = swarm.vehicle_state(1)
    assert snap.mode is FlightMode.HOLD and not snap.gcs_link_lost
    # the ground station goes silent: RTL after the timeout, then it lands at home
    snap = swarm.wait_until(1, lambda s: s.mode is FlightMode.RTL, timeout_s=3.0)
    assert snap.gcs_link_lost
    assert (
        gcs.recv("STATUSTEXT", sysid=1, cond=lambda m: "ground station lost" in m.text) is not None
    )
    swarm.wait_until(1, lambda s: s.landed, timeout_s=10.0)
    gcs.heartbeat(1)
    swarm.wait_until(1, lambda s: not s.gcs_link_lost, timeout_s=2.0)


# -- low battery ----------------------------------------------------------------------------
def test_low_battery_rtl_leave_and_rejoin(gcs, make_swarm) -> None:
    swarm = make_swarm(2, recharge_s=30.0, speedup=50.0, gcs_timeout_s=None)
    assert gcs.upload(1, waypoints(10, hold_s=5.0)) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(1, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED
    swarm.wait_until(1, lambda s: len(s.reached_seqs) >= 2, timeout_s=10)
    swarm.inject(1, Fault.battery_failure(0.15))  # below low_battery_fraction 0.2
    snap = swarm.wait_until(1, lambda s: s.mode is FlightMode.RTL, timeout_s=2)
    assert not snap.mission_finished
    assert gcs.recv("STATUSTEXT", sysid=1, cond=lambda m: "Low battery" in m.text) is not None
    snap = swarm.wait_until(1, lambda s: s.phase is VehiclePhase.RECHARGING, timeout_s=10)
    assert snap.landed and math.isclose(snap.lat_deg, snap.home_lat_deg, abs_tol=1e-6)
    # off the link: no heartbeat from 1 while 2 keeps beating
    gcs.drain(0.1)
    assert gcs.recv("HEARTBEAT", sysid=1, timeout_s=0.3) is None
    assert gcs.recv("HEARTBEAT", sysid=2, timeout_s=1.5) is not None
    # back after recharge_s (30 simulated s = 0.6 s here) with a full battery, disarmed, armable
    snap = swarm.wait_until(1, lambda s: s.phase is VehiclePhase.ACTIVE, timeout_s=3)
    assert snap.battery_fraction == 1.0 and not snap.armed
    assert gcs.recv("HEARTBEAT", sysid=1, timeout_s=2.0) is not None
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_low_battery_on_the_ground_leaves_recharges_and_rejoins(gcs, make_swarm) -> None:
    swarm = make_swarm(1, recharge_s=30.0, speedup=50.0, gcs_timeout_s=None)
    swarm.inject(1, Fault.battery_failure(0.1))  # never armed: nothing to fly home
    snap = swarm.wait_until(1, lambda s: s.phase is VehiclePhase.RECHARGING, timeout_s=3)
    assert snap.landed and not snap.armed
    snap = swarm.wait_until(1, lambda s: s.phase is VehiclePhase.ACTIVE, timeout_s=3)
    assert snap.battery_fraction == 1.0
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_battery_drains_by_eq12_and_low_battery_refuses_arming(gcs, make_swarm) -> None:
    swarm = make_swarm(
        2,
        speedup=20.0,
        gcs_timeout_s=None,
        recharge_s=2000.0,
        vehicle_options={"recharge_silent": False},
    )
    assert gcs.upload(1, waypoints(1, hold_s=20.0)) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(1, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED
    s0 = swarm.wait_until(1, lambda s: 0 in s.reached_seqs, timeout_s=10)
    time.sleep(0.3)  # 6 simulated seconds of holding = collecting
    s1 = swarm.vehicle_state(1)
    assert s1.reached_seqs == (0,)
    dt = s1.sim_time_s - s0.sim_time_s
    rate_w = (s1.battery_used_j - s0.battery_used_j) / dt
    assert rate_w == pytest.approx(300.0 + 5.0, rel=0.02)  # P_oper + P_comm while collecting
    swarm.inject(1, Fault.battery_failure(0.1))
    s2 = swarm.wait_until(1, lambda s: s.phase is VehiclePhase.RECHARGING, timeout_s=10)
    # recharging on the link (recharge_silent off): heartbeats go on, arming is refused
    assert gcs.recv("HEARTBEAT", sysid=1, timeout_s=2.0) is not None
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    time.sleep(0.2)
    assert swarm.vehicle_state(1).battery_fraction > s2.battery_fraction  # charging
    # a battery failure on the ground: arming refused too
    swarm.inject(2, Fault.battery_failure(0.05))
    assert gcs.command(2, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_TEMPORARILY_REJECTED
    # a NaN where an integer belongs is DENIED, not a crash
    assert gcs.command(2, M.MAV_CMD_DO_SET_MODE, math.nan, math.nan) == M.MAV_RESULT_DENIED


# -- signing ----------------------------------------------------------------------------------
def test_signing_drops_unsigned_forged_and_replayed(gcs, make_swarm) -> None:
    key = os.urandom(32)
    gcs.parser.signing.secret_key = key  # our parser now checks the vehicles' signatures
    swarm = make_swarm(1, signing_key=key, gcs_timeout_s=None)
    hb = gcs.recv("HEARTBEAT", sysid=1)
    assert hb is not None and hb.get_signed()  # outgoing packets are signed
    arm = gcs.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)

    gcs.send(1, arm)  # unsigned
    forger = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    forger.signing.secret_key = os.urandom(32)
    forger.signing.sign_outgoing = True
    forger.signing.timestamp = swarm.vehicle_state(1).counters.rx_packets + 10**12
    gcs.send_raw(1, arm.pack(forger))  # signed with the wrong key
    assert gcs.recv("COMMAND_ACK", sysid=1, timeout_s=0.5) is None

    gcs.mav.signing.secret_key = key
    gcs.mav.signing.sign_outgoing = True
    from sim.emulator.wire import signing_timestamp_now

    gcs.mav.signing.timestamp = signing_timestamp_now()
    good = gcs.send(
        1, gcs.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    )
    ack = gcs.recv("COMMAND_ACK", sysid=1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED  # a signed disarm is obeyed
    gcs.send_raw(1, good)  # the very same packet again: a replay
    assert gcs.recv("COMMAND_ACK", sysid=1, timeout_s=0.5) is None
    # a stale packet from a new stream (link id 7) two minutes old
    old = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    old.signing.secret_key = key
    old.signing.sign_outgoing = True
    old.signing.link_id = 7
    old.signing.timestamp = signing_timestamp_now() - 120 * 100_000
    gcs.send_raw(1, arm.pack(old))
    assert gcs.recv("COMMAND_ACK", sysid=1, timeout_s=0.5) is None

    snap = swarm.vehicle_state(1)
    assert not snap.armed  # never acted on
    c = snap.counters
    assert (c.unsigned, c.forged, c.replayed) == (1, 1, 2)


def test_replay_after_restart_with_persisted_signing_state(gcs, make_swarm, tmp_path) -> None:
    key = os.urandom(32)
    state = tmp_path / "signing.json"
    from sim.emulator.wire import signing_timestamp_now

    gcs.mav.signing.secret_key = key
    gcs.mav.signing.sign_outgoing = True
    gcs.mav.signing.timestamp = signing_timestamp_now()
    first = make_swarm(1, signing_key=key, signing_state_file=state, gcs_timeout_s=None)
    packet = gcs.send(
        1, gcs.mav.command_long_encode(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
    )
    assert gcs.recv("COMMAND_ACK", sysid=1) is not None
    first.stop()
    assert "key" not in state.read_text() and key.hex() not in state.read_text()
    gcs.drain(0.2)  # the first swarm's last packets
    gcs.peers.clear()
    second = make_swarm(1, signing_key=key, signing_state_file=state, gcs_timeout_s=None)
    gcs.send_raw(1, packet)  # captured before the restart
    assert gcs.recv("COMMAND_ACK", sysid=1, timeout_s=0.5) is None
    assert second.vehicle_state(1).counters.replayed == 1
    assert gcs.command(1, M.MAV_CMD_GET_HOME_POSITION) == M.MAV_RESULT_ACCEPTED  # fresh ones pass


# -- garbage, truncated frames, bad CRC -------------------------------------------------------
def test_garbage_truncated_and_bad_crc_are_counted_and_skipped(gcs, make_swarm) -> None:
    swarm = make_swarm(1, gcs_timeout_s=None)
    good = gcs.encode(
        gcs.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
    )
    gcs.send_raw(1, b"\x00\x11garbage\x22")  # 10 garbage bytes
    gcs.send_raw(1, good[:-5])  # truncated
    bad = bytearray(good)
    bad[12] ^= 0xFF
    gcs.send_raw(1, bytes(bad))  # bad CRC
    gcs.send_raw(1, b"junk" + good)  # garbage in front of a good frame, same datagram
    ack = gcs.recv("COMMAND_ACK", sysid=1)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED  # the link keeps working
    c = swarm.vehicle_state(1).counters
    assert c.bad_crc == 1
    assert c.truncated_frames >= 1
    assert c.garbage_bytes >= 14
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED


def test_corrupted_downlink_is_survivable(gcs, make_swarm) -> None:
    """The vehicle's side of the same row: it can mangle what it sends, for ground-station tests."""
    swarm = make_swarm(1, gcs_timeout_s=None)
    swarm.inject(1, Fault.corruption(50, duration_s=1.5))
    hits = 0
    deadline = time.monotonic() + 1.2
    while time.monotonic() < deadline:
        if gcs.recv("GLOBAL_POSITION_INT", sysid=1, timeout_s=0.5) is not None:
            hits += 1
    c = gcs.counters
    assert c.bad_crc + c.truncated_frames + c.garbage_bytes > 0
    assert hits > 0
    time.sleep(0.4)  # the timed fault ends by itself
    assert (
        gcs.command(1, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        == M.MAV_RESULT_ACCEPTED
    )


# -- link faults, kill, join ------------------------------------------------------------------
def test_link_cut_kill_and_join(gcs, make_swarm) -> None:
    swarm = make_swarm(3, gcs_timeout_s=None)
    swarm.inject(2, Fault.link_cut(0.6))
    gcs.drain(0.1)
    assert gcs.recv("HEARTBEAT", sysid=2, timeout_s=0.4) is None
    assert gcs.recv("HEARTBEAT", sysid=2, timeout_s=2.0) is not None  # back after the cut
    swarm.kill(3)
    gcs.drain(0.1)
    assert gcs.recv("HEARTBEAT", sysid=3, timeout_s=1.3) is None
    assert 3 not in swarm.ports and swarm.vehicle_state(3).phase is VehiclePhase.KILLED
    new = swarm.add_vehicle()
    assert new == 4 and new in swarm.ports
    assert gcs.recv("HEARTBEAT", sysid=4, timeout_s=2.0) is not None
    # duplication: the same MAVLink seq arrives twice
    swarm.inject(1, Fault.duplication(100, duration_s=1.0))
    gcs.drain(0.05)
    seen: list[int] = []
    for _ in range(6):
        m = gcs.recv("GLOBAL_POSITION_INT", sysid=1, timeout_s=1.0)
        assert m is not None
        seen.append(m.get_seq())
    assert len(set(seen)) < len(seen)
