"""Pure parts of the emulator against hand-computed values: kinematics, eq. (12) drain,
geodesy, framing and signature checks through in-memory buffers, item validation, faults."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim.emulator import Fault, FlightMode, LinkCounters, MissionItem
from sim.emulator.faults import LinkImpairment
from sim.emulator.firmware import PX4
from sim.emulator.kinematics import (
    battery_drain_j,
    geodetic_to_local,
    local_to_geodetic,
    step_toward,
)
from sim.emulator.mission_protocol import validate_item
from sim.emulator.types import EmulatorError
from sim.emulator.wire import SigningState, load_signing_key, parse_datagram, signing_timestamp_now

M = mavlink


def test_step_toward_moves_at_speed_and_stops_on_target() -> None:
    pos = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 10.0], [5.0, 5.0, 5.0]])
    target = np.array([[30.0, 40.0, 0.0], [3.0, 4.0, 16.0], [0.0, 0.0, 0.0]])
    new, dh, dz = step_toward(
        pos,
        target,
        h_speed_m_s=np.array([10.0, 10.0, 10.0]),
        v_speed_m_s=np.array([3.0, 3.0, 3.0]),
        dt_s=1.0,
        active=np.array([True, True, False]),
    )
    np.testing.assert_allclose(new[0], [6.0, 8.0, 0.0])  # 10 m along (3, 4, 0)/5
    np.testing.assert_allclose(new[1], [3.0, 4.0, 13.0])  # 5 m away: stops on it; climbs 3 m
    np.testing.assert_allclose(new[2], pos[2])  # inactive
    np.testing.assert_allclose(dh, [40.0, 0.0, math.hypot(5, 5)])
    np.testing.assert_allclose(dz, [0.0, 3.0, -5.0])


def test_battery_drain_is_eq12_per_step() -> None:
    drain = battery_drain_j(
        p_oper_w=300.0,
        p_comm_w=5.0,
        dt_s=2.0,
        airborne=np.array([True, True, False, False]),
        collecting=np.array([False, True, True, False]),
    )
    np.testing.assert_allclose(drain, [600.0, 610.0, 0.0, 0.0])


def test_geodesy_round_trip_and_scale() -> None:
    lat, lon = local_to_geodetic(
        np.array([0.0, 1000.0]), np.array([1000.0, 0.0]), origin_lat_deg=25.3, origin_lon_deg=51.5
    )
    # 1 km north is 1 km of meridian arc on the WGS84 ellipsoid (sim.geo; it was a sphere of the
    # equatorial radius here, 0.5 % short): 1000 / M rad, M the meridional radius at mid-arc
    f = 1 / 298.257223563
    e2 = f * (2 - f)
    phi = math.radians(25.3 + 0.0045)
    m = 6_378_137.0 * (1 - e2) / (1 - e2 * math.sin(phi) ** 2) ** 1.5
    assert lat[0] - 25.3 == pytest.approx(math.degrees(1000 / m), rel=1e-7)
    e, n = geodetic_to_local(lat, lon, origin_lat_deg=25.3, origin_lon_deg=51.5)
    np.testing.assert_allclose(e, [0.0, 1000.0], atol=1e-6)
    np.testing.assert_allclose(n, [1000.0, 0.0], atol=1e-6)


def test_px4_custom_modes() -> None:
    assert PX4.custom_mode(FlightMode.MISSION) == (4 << 24) | (4 << 16)
    assert PX4.custom_mode(FlightMode.RTL) == (5 << 24) | (4 << 16)
    assert PX4.custom_mode(FlightMode.GUIDED) == PX4.custom_mode(FlightMode.HOLD)  # refused
    assert PX4.mode_of(4, 3) is FlightMode.HOLD
    assert PX4.mode_of(3, 0) is FlightMode.HOLD  # POSCTL flown as hold
    assert PX4.mode_of(6, 0) is None  # OFFBOARD
    assert PX4.mode_of(1, 0) is None  # MANUAL


def _frames(n: int = 2) -> tuple[mavlink.MAVLink, list[bytes]]:
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    out = []
    for _ in range(n):
        out.append(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav))
        mav.seq += 1
    return mav, out


def test_parse_counts_garbage_truncation_and_crc() -> None:
    _, (a, b) = _frames()
    dec = mavlink.MAVLink(None)
    c = LinkCounters()
    bad = bytearray(b)
    bad[-1] ^= 0x55
    data = b"xyz" + a + bytes(bad) + a[:-3]
    msgs = parse_datagram(data, decoder=dec, counters=c, signing=None)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert c.garbage_bytes >= 3 and c.bad_crc == 1 and c.truncated_frames >= 1
    # a marker byte in garbage does not swallow the frame behind it
    c2 = LinkCounters()
    assert len(parse_datagram(b"\xfd\x09" + a, decoder=dec, counters=c2, signing=None)) == 1


def test_signing_state_classifies_failures() -> None:
    key = os.urandom(32)
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = signing_timestamp_now()
    first = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    second = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    dec = mavlink.MAVLink(None)
    state = SigningState(key=key)
    c = LinkCounters()
    assert len(parse_datagram(first + second, decoder=dec, counters=c, signing=state)) == 2
    assert len(parse_datagram(first, decoder=dec, counters=c, signing=state)) == 0  # replay
    forged = bytearray(second)
    forged[-1] ^= 1
    assert len(parse_datagram(bytes(forged), decoder=dec, counters=c, signing=state)) == 0
    unsigned_mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    unsigned = unsigned_mav.heartbeat_encode(6, 8, 0, 0, 4).pack(unsigned_mav)
    assert len(parse_datagram(unsigned, decoder=dec, counters=c, signing=state)) == 0
    assert (c.replayed, c.forged, c.unsigned) == (1, 1, 1)


def test_load_signing_key_formats(tmp_path) -> None:
    key = os.urandom(32)
    (tmp_path / "hex").write_text(key.hex() + "\n")
    (tmp_path / "raw").write_bytes(key)
    (tmp_path / "pass").write_text("correct horse\n")
    assert load_signing_key(tmp_path / "hex") == key
    assert load_signing_key(tmp_path / "raw") == key
    assert len(load_signing_key(tmp_path / "pass")) == 32
    with pytest.raises(EmulatorError, match="cannot read"):
        load_signing_key(tmp_path / "missing")


def _item(**kw) -> MissionItem:
    base = dict(
        seq=0,
        frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command=M.MAV_CMD_NAV_WAYPOINT,
        current=0,
        autocontinue=1,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=math.nan,
        x=253000000,
        y=515000000,
        z=30.0,
    )
    base.update(kw)
    return MissionItem(**base)


@pytest.mark.parametrize(
    ("kw", "code"),
    [
        ({}, M.MAV_MISSION_ACCEPTED),
        ({"x": 900_000_001}, M.MAV_MISSION_INVALID_PARAM5_X),
        ({"y": 1_800_000_001}, M.MAV_MISSION_INVALID_PARAM6_Y),
        ({"z": math.inf}, M.MAV_MISSION_INVALID_PARAM7),
        ({"frame": M.MAV_FRAME_BODY_NED}, M.MAV_MISSION_UNSUPPORTED_FRAME),
        ({"command": 9999}, M.MAV_MISSION_UNSUPPORTED),
        ({"command": M.MAV_CMD_NAV_TAKEOFF, "x": 0, "y": 0}, M.MAV_MISSION_ACCEPTED),
        ({"command": M.MAV_CMD_DO_JUMP, "frame": 2, "param1": 7.0}, M.MAV_MISSION_INVALID_PARAM1),
        ({"command": M.MAV_CMD_DO_CHANGE_SPEED, "frame": 2, "param2": 5.0}, M.MAV_MISSION_ACCEPTED),
    ],
)
def test_validate_item(kw, code) -> None:
    assert validate_item(_item(**kw), mission_type=0, count=3) == code


def test_link_impairment_loss_duplication_reorder_cut() -> None:
    got: list[int] = []
    link = LinkImpairment(np.random.default_rng(1))
    link.apply(Fault.packet_loss(50), now_s=0.0)
    for i in range(1000):
        link.downlink((i,), 0.0, got.append)
    assert 400 < len(got) < 600
    got.clear()
    link.apply(Fault.duplication(100), now_s=0.0)
    link.downlink((1,), 0.0, got.append)
    assert got == [1, 1]
    got.clear()
    link.apply(Fault.reordering(100), now_s=0.0)
    link.downlink((1,), 0.0, got.append)
    link.downlink((2,), 0.0, got.append)
    link.flush(1.0, got.append, got.append)
    assert got == [2, 1]
    got.clear()
    link.apply(Fault.link_cut(2.0), now_s=10.0)
    assert not link.downlink((1,), 11.0, got.append) and not link.uplink((1,), 11.0, got.append)
    assert link.downlink((2,), 12.5, got.append) and got == [2]
    link.apply(Fault(packet_loss_pct=100, duration_s=1.0), now_s=20.0)
    link.flush(21.5, got.append, got.append)
    assert link.downlink((3,), 21.5, got.append)  # the timed fault expired


def test_corruption_mangles_datagrams() -> None:
    got: list[bytes] = []
    link = LinkImpairment(np.random.default_rng(3))
    link.apply(Fault.corruption(100), now_s=0.0)
    _, (frame, _) = _frames()
    for _ in range(30):
        link.downlink((frame,), 0.0, got.append)
    c = LinkCounters()
    dec = mavlink.MAVLink(None)
    good = sum(len(parse_datagram(d, decoder=dec, counters=c, signing=None)) for d in got)
    assert len(got) == 30 and all(d != frame for d in got)
    assert c.bad_crc > 0 and c.truncated_frames > 0 and c.garbage_bytes > 0
    assert good > 0  # garbage in front of an intact frame still yields the frame


def test_link_faults_are_deterministic_per_seed() -> None:
    def run(seed: int) -> list[int]:
        got: list[int] = []
        link = LinkImpairment(np.random.default_rng(seed))
        link.apply(Fault(packet_loss_pct=30, duplicate_pct=20, reorder_pct=20), now_s=0.0)
        for i in range(300):
            link.downlink((i,), 0.0, got.append)
        return got

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_fault_validation() -> None:
    with pytest.raises(EmulatorError, match="packet_loss_pct"):
        Fault(packet_loss_pct=120)
    with pytest.raises(EmulatorError, match="battery_fraction"):
        Fault.battery_failure(1.5)
