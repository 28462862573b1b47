import numpy as np
import pytest

from planner.experiments.stats import (
    bootstrap_ci,
    improvement_scores,
    iqm,
    probability_of_improvement,
    summarize,
)


def test_iqm_hand_computed():
    assert iqm([1, 2, 3, 4]) == pytest.approx(2.5)  # drop 1 and 4
    assert iqm([100, 1, 7, 2, 6, 3, 5, 4]) == pytest.approx(4.5)  # drop 1, 2, 7, 100
    assert iqm([1, 2, 3, 4, 5]) == pytest.approx(3.0)  # floor(1.25) = 1 each end: mean(2, 3, 4)
    assert iqm([5.0]) == 5.0
    assert np.isnan(iqm([]))


def test_bootstrap_constant_and_two_points():
    assert bootstrap_ci([3.0, 3.0, 3.0]) == (3.0, 3.0)
    assert bootstrap_ci([7.0]) == (7.0, 7.0)
    # resamples of [0, 1] have IQM (= mean for n=2) 0, 0.5 or 1 with prob 1/4, 1/2, 1/4,
    # so the 2.5 % and 97.5 % quantiles of 2000 resamples are 0 and 1
    assert bootstrap_ci([0.0, 1.0], n_boot=2000, seed=1) == (0.0, 1.0)


def test_bootstrap_matches_manual_resampling():
    x = np.array([0.2, 0.9, 0.4, 0.7, 0.1])
    lo, hi = bootstrap_ci(x, n_boot=500, seed=3)
    rng = np.random.default_rng(3)
    idx = rng.integers(0, 5, size=(500, 5))
    stats = []
    for row in idx:
        s = np.sort(x[row])
        stats.append(s[1:4].mean())  # n = 5: drop one at each end
    assert (lo, hi) == pytest.approx(tuple(np.quantile(stats, [0.025, 0.975])))
    assert lo <= iqm(x) <= hi
    assert bootstrap_ci(x, n_boot=500, seed=3) == (lo, hi)  # seeded


def test_summarize():
    s = summarize([1, 2, 3, 4])
    assert s["per_seed"] == [1.0, 2.0, 3.0, 4.0]
    assert s["iqm"] == pytest.approx(2.5)
    assert s["ci95"][0] <= 2.5 <= s["ci95"][1]


def test_improvement_scores_count_ties_as_half():
    assert improvement_scores([3, 1, 2, 2.0 + 1e-12], [1, 3, 2, 2]).tolist() == [1.0, 0.0, 0.5, 0.5]
    with pytest.raises(ValueError, match="pair them"):
        improvement_scores([1, 2], [1])


def test_probability_of_improvement_hand_computed_and_seeded():
    # 3 wins, 1 tie, 1 loss: (3 + 0.5) / 5 = 0.7
    x, y = [5, 4, 3, 2, 0], [1, 1, 1, 2, 9]
    lo, mid, hi = probability_of_improvement(x, y, n_boot=1000, seed=2)
    assert mid == pytest.approx(0.7)
    assert lo <= mid <= hi and 0.0 <= lo and hi <= 1.0
    s = np.array([1, 1, 1, 0.5, 0])
    rng = np.random.default_rng(2)
    means = s[rng.integers(0, 5, size=(1000, 5))].mean(axis=1)
    assert (lo, hi) == pytest.approx(tuple(np.quantile(means, [0.025, 0.975])))
    assert probability_of_improvement([1, 2], [1, 2]) == (0.5, 0.5, 0.5)  # all ties
    assert probability_of_improvement([2.0], [1.0]) == (1.0, 1.0, 1.0)
    assert all(np.isnan(v) for v in probability_of_improvement([], []))
