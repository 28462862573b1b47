"""Copter kinematics with the autopilots' default parameters: acceleration, a climb rate and a
stop at every waypoint, checked against hand-computed trapezoidal profiles."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sim.emulator import EmulatorSwarm
from sim.emulator.firmware import ARDUPILOT, PX4
from sim.emulator.kinematics import step_toward, step_with_accel
from sim.emulator.testing import HOME, M


def _leg_time_s(
    distance_m: float, *, v_m_s: float, a_m_s2: float, dt_s: float = 0.01
) -> tuple[float, float]:
    """Fly one straight leg from rest with step_with_accel; (time to arrive, top speed)."""
    pos = np.zeros((1, 3))
    target = np.array([[distance_m, 0.0, 0.0]])
    speed = np.zeros(1)
    t, top = 0.0, 0.0
    while True:
        pos, speed, dist_h, _ = step_with_accel(
            pos,
            target,
            speed_h_m_s=speed,
            max_h_speed_m_s=np.array([v_m_s]),
            accel_m_s2=np.array([a_m_s2]),
            v_speed_m_s=np.array([1.0]),
            dt_s=dt_s,
            active=np.array([True]),
        )
        t += dt_s
        top = max(top, float(speed[0]))
        if dist_h[0] <= 1e-9:
            return t, top
        assert t < 1000


def _trapezoid_s(d: float, v: float, a: float) -> float:
    """Time of a rest-to-rest leg: accelerate at a to v, cruise, brake at a (or a triangle)."""
    if d >= v * v / a:
        return 2 * v / a + (d - v * v / a) / v
    return 2 * math.sqrt(d / a)


@pytest.mark.parametrize("fw", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_an_88_m_leg_takes_the_trapezoid_time(fw) -> None:
    t, top = _leg_time_s(88.0, v_m_s=fw.cruise_m_s, a_m_s2=fw.accel_m_s2)
    want = _trapezoid_s(88.0, fw.cruise_m_s, fw.accel_m_s2)  # ArduCopter 12.8 s, PX4 19.3 s
    assert t == pytest.approx(want, abs=0.1)
    assert top == pytest.approx(fw.cruise_m_s)
    # the point mass of the paper's model would take d / V
    assert t > 88.0 / fw.cruise_m_s + 0.5


def test_a_short_leg_never_reaches_cruise_and_stops_on_the_waypoint() -> None:
    t, top = _leg_time_s(10.0, v_m_s=10.0, a_m_s2=2.5)
    assert t == pytest.approx(2 * math.sqrt(10.0 / 2.5), abs=0.1) and top < 5.1


def test_infinite_acceleration_is_the_point_mass() -> None:
    rng = np.random.default_rng(3)
    pos, target = rng.uniform(-50, 50, (4, 3)), rng.uniform(-50, 50, (4, 3))
    h, v, act = np.full(4, 10.0), np.full(4, 3.0), np.array([True, True, False, True])
    a, dh_a, dz_a = step_toward(pos, target, h_speed_m_s=h, v_speed_m_s=v, dt_s=0.1, active=act)
    b, _, dh_b, dz_b = step_with_accel(
        pos,
        target,
        speed_h_m_s=np.zeros(4),
        max_h_speed_m_s=h,
        accel_m_s2=np.full(4, np.inf),
        v_speed_m_s=v,
        dt_s=0.1,
        active=act,
    )
    np.testing.assert_allclose(a, b)
    np.testing.assert_allclose(dh_a, dh_b)
    np.testing.assert_allclose(dz_a, dz_b)


@pytest.mark.parametrize("fw", [ARDUPILOT, PX4], ids=["ardupilot", "px4"])
def test_an_emulated_vehicle_climbs_at_the_firmware_rate(gcs, fw) -> None:
    with EmulatorSwarm(
        1,
        base_port=0,
        gcs_port=gcs.port,
        home_lat_lon=HOME,
        speedup=10.0,
        firmware=fw.name,
        kinematics="firmware",
        gcs_timeout_s=None,
    ) as swarm:
        gcs.discover([1])
        assert gcs.command(1, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert (
            gcs.command(
                1,
                M.MAV_CMD_NAV_TAKEOFF,
                0,
                0,
                0,
                math.nan,
                math.nan,
                math.nan,
                40.0,
            )
            == M.MAV_RESULT_ACCEPTED
        )

        def at(alt_m: float) -> float:
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline:
                s = swarm.vehicle_state(1)
                if s.relative_altitude_m >= alt_m:
                    return s.sim_time_s
                time.sleep(0.005)
            raise AssertionError(f"never reached {alt_m} m")

        t5, t25 = at(5.0), at(25.0)
    assert 20.0 / (t25 - t5) == pytest.approx(fw.climb_m_s, rel=0.15)
