"""The copter completion-time model (uav.kinematics = copter): legs accelerated and braked to a
stop at every waypoint, the climb before the first slot, against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.config import Scenario
from sim.core import SwarmBatch
from sim.emulator.firmware import ARDUPILOT, PX4, calibrated_scenario
from sim.energy import climb_time_s, copter_leg_time_s
from sim.errors import ScenarioError
from sim.model import SystemModel


def _copter(**kin) -> Scenario:
    return Scenario.model_validate({"uav": {"kinematics": {"model": "copter", **kin}}})


@pytest.mark.parametrize(
    ("d", "v", "a", "r", "want"),
    [
        # ArduCopter defaults over one 88 m cell: 8.8 s cruise + 4 s of accelerating and braking,
        # less the last 2 m of braking (sqrt(2 r / a))
        (88.0, 10.0, 2.5, 2.0, 88 / 10 + 10 / 2.5 - math.sqrt(2 * 2 / 2.5)),
        # PX4's 10 m radius is longer than its 4.17 m braking: the leg ends in the cruise
        (88.0, 5.0, 3.0, 10.0, 5 / 3 + (88 - 10 - 25 / 6) / 5),
        # a short leg is a triangle and never reaches V
        (10.0, 10.0, 2.5, 0.0, 2 * math.sqrt(10 / 2.5)),
        # a radius past the top of the triangle ends the leg in the acceleration
        (10.0, 10.0, 2.5, 8.0, math.sqrt(2 * 2 / 2.5)),
        (0.0, 10.0, 2.5, 2.0, 0.0),
    ],
)
def test_leg_times_by_hand(d, v, a, r, want) -> None:
    assert float(
        copter_leg_time_s(d, speed_m_s=v, accel_m_s2=a, acceptance_radius_m=r)
    ) == pytest.approx(want)


def test_a_leg_is_never_shorter_than_the_point_mass_less_the_radius() -> None:
    d = np.linspace(1.0, 500.0, 200)
    t = copter_leg_time_s(d, speed_m_s=10.0, accel_m_s2=2.5, acceptance_radius_m=2.0)
    assert np.all(t >= (d - 2.0) / 10.0 - 1e-12)
    assert np.all(np.diff(t) > 0)  # longer legs take longer


def test_climb_time() -> None:
    assert climb_time_s(100.0, 2.5) == pytest.approx(40.0)


def test_the_paper_model_is_unchanged_by_default() -> None:
    m = SystemModel.from_scenario(Scenario())
    assert m.launch_s == 0.0
    np.testing.assert_allclose(m.action_travel_s[1:], 8.8)
    assert SwarmBatch(m).t_max_s == 200.0


def test_the_copter_model_counts_the_climb_against_t_max() -> None:
    m = SystemModel.from_scenario(_copter())
    assert m.launch_s == pytest.approx(40.0)
    np.testing.assert_allclose(m.action_travel_s[1:], 12.8 - math.sqrt(1.6))
    core = SwarmBatch(m)
    assert core.t_max_s == pytest.approx(160.0)
    core.reset(n_active=1)
    # fly east and west until the budget ends: every move's time counts, and the climb too
    moves = 0
    while not core.done[0]:
        core.step(np.full((1, core.U), 3 if moves % 2 == 0 else 4))
        moves += 1
    done = core.metrics()["completion_time_s"][0]
    assert done <= 200.0 + 1e-9
    assert done == pytest.approx(40.0 + core.time_used_s[0, 0])


def test_a_climb_that_uses_up_t_max_is_a_scenario_error() -> None:
    with pytest.raises(ScenarioError, match=r"mission\.t_max_s.*climb_m_s"):
        SystemModel.from_scenario(_copter(climb_m_s=0.5))


@pytest.mark.parametrize("fw", [PX4, ARDUPILOT], ids=["px4", "ardupilot"])
def test_calibrated_scenario_takes_the_firmware_defaults(fw) -> None:
    sc = calibrated_scenario(Scenario(), fw.name)
    assert sc.uav.speed_m_s == fw.cruise_m_s
    k = sc.uav.kinematics
    assert (k.model, k.accel_m_s2, k.climb_m_s, k.acceptance_radius_m) == (
        "copter",
        fw.accel_m_s2,
        fw.climb_m_s,
        fw.acceptance_radius_m,
    )
    with pytest.raises(ValueError, match="firmware"):
        calibrated_scenario(Scenario(), "inav")
