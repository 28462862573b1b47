"""Eqs. (8)-(13) and (17), and the demand-satisfaction metric, by hand."""

import numpy as np
import pytest

from sim import demand, energy


def test_data_time_eq8():
    assert energy.data_time_s(1e6, np.array([2e6, 4e6])) == pytest.approx(0.5 + 0.25)
    per_dev = energy.data_time_s(1e6, np.array([2e6, 4e6]), axis=None)
    np.testing.assert_allclose(per_dev, [0.5, 0.25])


def test_travel_and_completion_eqs_9_to_11():
    assert energy.travel_time_s(88.0, 10.0) == pytest.approx(8.8)
    assert energy.mission_time_s([8.8, 8.8, 0.0]) == pytest.approx(17.6)
    assert energy.completion_time_s(0.5, 17.6) == pytest.approx(18.1)
    np.testing.assert_array_equal(
        energy.within_time_budget([199.0, 200.0, 201.0], 200.0), [True, True, False]
    )


def test_energy_eq12_eq13():
    e = energy.uav_energy_j(p_oper_w=300.0, p_comm_w=5.0, d_tot_s=9.3, d_data_s=0.5)
    assert e == pytest.approx(300 * 9.3 + 5 * 0.5)
    es = np.array([100.0, 200.0, 300.0])
    assert energy.total_energy_j(es, [1, 0, 1]) == pytest.approx(400.0)
    s, n = energy.split_energy_j(es, [1, 0, 1])
    assert (s, n) == (pytest.approx(400.0), pytest.approx(200.0))


def test_reward_omega_eq17():
    assert demand.reward_omega([2, 1, 0]) == pytest.approx(1 / 4)
    assert demand.reward_omega([0, 0, 0]) == pytest.approx(1.0)


def test_demand_satisfaction_and_coverage():
    assert demand.demand_satisfaction([3, 1, 0], [3, 2, 2]) == pytest.approx((1 + 0.5 + 0) / 3)
    assert demand.demand_satisfaction([9, 9, 9], [3, 2, 2]) == pytest.approx(1.0)  # capped at 1
    assert demand.coverage([0, 2, 1, 0]) == pytest.approx(0.5)
