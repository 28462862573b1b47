"""How a vehicle flies a mission: acceptance radius, hold time, DO_JUMP, DO_CHANGE_SPEED,
NAV_LAND, set current, clear, fence/rally plans, speed from the scenario."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sim.config import parse_scenario
from sim.emulator import FlightMode, MissionEndAction
from sim.emulator.fleet_arrays import FleetArrays, VehicleConfig
from sim.emulator.kinematics import geodetic_to_local, local_to_geodetic, step_toward
from sim.emulator.testing import HOME, M, waypoints
from sim.emulator.vehicle import Vehicle
from sim.mavlink_enums import PX4_MODES

pytestmark = pytest.mark.timeout(60)


def _wp(
    lat: float,
    lon: float,
    *,
    alt: float = 20.0,
    hold: float = 0.0,
    radius: float = 0.0,
    command: int = 16,
) -> dict:
    return dict(
        frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        command=command,
        current=0,
        autocontinue=1,
        param1=hold,
        param2=radius,
        param3=0.0,
        param4=math.nan,
        x=int(round(lat * 1e7)),
        y=int(round(lon * 1e7)),
        z=alt,
    )


def _plain(command: int, p1: float = 0.0, p2: float = 0.0) -> dict:
    return dict(
        frame=M.MAV_FRAME_MISSION,
        command=command,
        current=0,
        autocontinue=1,
        param1=p1,
        param2=p2,
        param3=0.0,
        param4=0.0,
        x=0,
        y=0,
        z=0.0,
    )


def _distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    e, n = geodetic_to_local(lat2, lon2, origin_lat_deg=lat1, origin_lon_deg=lon1)
    return math.hypot(float(e), float(n))


def _start(gcs, sysid: int, items: list[dict]) -> None:
    assert gcs.upload(sysid, items) == M.MAV_MISSION_ACCEPTED
    assert gcs.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert gcs.command(sysid, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED


class _Harness:
    """One Vehicle without sockets or threads, stepped by hand at a fixed dt (deterministic)."""

    def __init__(self) -> None:
        self.fleet = FleetArrays()
        self.sent: list[bytes] = []
        self.v = Vehicle(
            sysid=1,
            slot=self.fleet.add_slot(),
            port=0,
            fleet=self.fleet,
            config=VehicleConfig(),
            home_m=(0.0, 0.0),
            origin=HOME,
            rng=np.random.default_rng(0),
            signing_key=None,
            gcs_addr=("127.0.0.1", 9),
            sendto=lambda data, addr: self.sent.append(data),
            wall_s=0.0,
            sim_s=0.0,
        )
        self.sim_s = 0.0
        #: (seq, sim time, position) at each MISSION_ITEM_REACHED
        self.reached: list[tuple[int, float, np.ndarray]] = []

    def fly(self, items: list[dict], *, until_s: float, dt_s: float = 0.05) -> None:
        from sim.emulator.mission_protocol import item_from_message

        enc = self.v.enc
        plan = tuple(
            item_from_message(enc.mission_item_int_encode(1, 1, k, **it, mission_type=0))
            for k, it in enumerate(items)
        )
        self.v.mission.plans[0] = plan
        assert self.v.arm() == M.MAV_RESULT_ACCEPTED
        assert self.v.request_mode(FlightMode.MISSION) == M.MAV_RESULT_ACCEPTED
        f = self.fleet
        while self.sim_s < until_s and not self.v.mission_finished:
            pos, dh, dz = step_toward(
                f.pos_m,
                f.target_m,
                h_speed_m_s=f.h_speed_m_s,
                v_speed_m_s=f.v_speed_m_s,
                dt_s=dt_s,
                active=f.moving,
            )
            f.pos_m[:] = pos
            self.sim_s += dt_s
            n = len(self.v.reached)
            self.v.update(dist_h_m=float(dh[0]), dz_m=float(dz[0]), sim_s=self.sim_s)
            for seq in self.v.reached[n:]:
                self.reached.append((seq, self.sim_s, f.pos_m[0].copy()))


def test_acceptance_radius_and_hold_time_deterministic() -> None:
    h = _Harness()
    far = local_to_geodetic(0.0, 100.0, origin_lat_deg=HOME[0], origin_lon_deg=HOME[1])
    items = [
        _wp(*HOME, alt=20.0),  # climb over home
        _wp(float(far[0]), float(far[1]), alt=20.0, radius=40.0),  # reached 40 m short
        _wp(*HOME, alt=20.0, hold=12.0),  # back, hold 12 s over home
        _wp(float(far[0]), float(far[1]), alt=20.0),  # default radius (2 m)
    ]
    h.fly(items, until_s=200.0)
    seqs = [r[0] for r in h.reached]
    assert seqs == [0, 1, 2, 3] and h.v.mission_finished
    _, t1, p1 = h.reached[1]
    assert p1[1] == pytest.approx(60.0, abs=0.6)  # 100 m north, reached at 40 m: y = 60 m
    _, t2, p2 = h.reached[2]
    _, t3, p3 = h.reached[3]
    assert p3[1] == pytest.approx(98.0, abs=0.6)  # default 2 m radius
    # after reaching 2 it holds 12 s, then flies 98 m at V = 10 m/s
    assert t3 - t2 == pytest.approx(12.0 + 98.0 / 10.0, abs=0.2)
    assert t1 - h.reached[0][1] == pytest.approx(60.0 / 10.0, abs=0.2)


def test_cruise_speed_on_the_wire(gcs, make_swarm) -> None:
    swarm = make_swarm(1, speedup=8.0, gcs_timeout_s=None)
    home = swarm.vehicle_state(1)
    far = (home.home_lat_deg + 0.0009, home.home_lon_deg)  # 100 m north
    _start(gcs, 1, [_wp(home.home_lat_deg, home.home_lon_deg), _wp(*far)])
    # cruising north at the scenario's V = 10 m/s (velocities are simulated m/s, not scaled)
    gpi = gcs.recv("GLOBAL_POSITION_INT", sysid=1, timeout_s=5, cond=lambda m: m.vx > 100)
    assert gpi is not None and gpi.vx == pytest.approx(1000, abs=5) and abs(gpi.vy) < 5
    assert (
        gcs.recv("MISSION_ITEM_REACHED", sysid=1, timeout_s=10, cond=lambda m: m.seq == 1)
        is not None
    )


def test_jump_speed_land_item_and_scenario_speed(gcs, make_swarm) -> None:
    scenario = parse_scenario({"uav": {"speed_m_s": 5.0}})
    swarm = make_swarm(1, speedup=40.0, gcs_timeout_s=None, scenario=scenario)
    h = swarm.vehicle_state(1)
    a = (h.home_lat_deg + 0.0003, h.home_lon_deg)
    b = (h.home_lat_deg + 0.0003, h.home_lon_deg + 0.0003)
    items = [
        _wp(*a),  # 0
        _wp(*b),  # 1
        _plain(M.MAV_CMD_DO_JUMP, 0, 1),  # 2: back to 0, once
        _plain(M.MAV_CMD_DO_CHANGE_SPEED, 1, 12.0),  # 3
        _wp(*a, command=M.MAV_CMD_NAV_LAND),  # 4: land at a
    ]
    _start(gcs, 1, items)
    s = swarm.wait_until(1, lambda s: s.mission_finished and s.landed, timeout_s=20)
    assert s.reached_seqs == (0, 1, 2, 0, 1, 2, 3, 4)
    assert _distance_m(s.lat_deg, s.lon_deg, *a) < 1.0  # landed at the item, not at home
    assert not s.armed
    assert swarm.config.speed_m_s == 5.0


def test_set_current_clear_and_fence_rally(gcs, make_swarm) -> None:
    swarm = make_swarm(1, gcs_timeout_s=None, mission_end_action=MissionEndAction.HOLD)
    items = waypoints(5)
    assert gcs.upload(1, items) == M.MAV_MISSION_ACCEPTED
    gcs.send(1, gcs.mav.mission_set_current_encode(1, 1, 3))
    cur = gcs.recv("MISSION_CURRENT", sysid=1, timeout_s=2, cond=lambda m: m.seq == 3)
    assert cur is not None and cur.total == 5
    assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    mission = PX4_MODES[FlightMode.MISSION]
    assert gcs.command(1, M.MAV_CMD_DO_SET_MODE, 1, mission[0], mission[1]) == M.MAV_RESULT_ACCEPTED
    s = swarm.wait_until(1, lambda s: s.mission_finished, timeout_s=10)
    assert s.reached_seqs == (3, 4)  # started at the current item
    assert s.mode is FlightMode.HOLD and not s.landed  # mission_end_action hold
    # fence and rally plans are stored apart from the mission
    fence = [
        dict(
            frame=M.MAV_FRAME_GLOBAL,
            command=M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
            current=0,
            autocontinue=0,
            param1=500.0,
            param2=0.0,
            param3=0.0,
            param4=0.0,
            x=int(HOME[0] * 1e7),
            y=int(HOME[1] * 1e7),
            z=0.0,
        )
    ]
    assert gcs.upload(1, fence, mission_type=M.MAV_MISSION_TYPE_FENCE) == M.MAV_MISSION_ACCEPTED
    bad_rally = [dict(fence[0], command=M.MAV_CMD_NAV_WAYPOINT)]
    assert (
        gcs.upload(1, bad_rally, mission_type=M.MAV_MISSION_TYPE_RALLY) == M.MAV_MISSION_UNSUPPORTED
    )
    assert len(swarm.vehicle_state(1).mission_items) == 5
    # clear all: mission gone, acknowledged
    gcs.send(1, gcs.mav.mission_clear_all_encode(1, 1, M.MAV_MISSION_TYPE_ALL))
    ack = gcs.recv("MISSION_ACK", sysid=1)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    assert swarm.vehicle_state(1).mission_items == ()
    assert gcs.download(1) == []
    time.sleep(0.05)
    assert gcs.command(1, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_DENIED  # nothing to fly
