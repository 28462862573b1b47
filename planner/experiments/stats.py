"""Aggregate statistics over seeds, as rliable (Agarwal et al. 2021) recommends.

Results are kept as per-seed arrays; the point estimate is the interquartile mean (IQM) and the
interval a percentile bootstrap over seeds. Every resampling draws from a seeded
``np.random.Generator``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["iqm", "bootstrap_ci", "summarize", "improvement_scores", "probability_of_improvement"]


def iqm(x: ArrayLike) -> float:
    """Interquartile mean: the mean of the middle 50 % of the values.

    Uses rliable's definition, ``scipy.stats.trim_mean(x, 0.25)``: sort, drop
    ``floor(0.25 n)`` values at each end, average the rest. ``nan`` for an empty array.
    """
    a = np.sort(np.asarray(x, dtype=float).ravel())
    n = a.size
    if n == 0:
        return float("nan")
    k = int(np.floor(0.25 * n))
    return float(a[k : n - k].mean())


def bootstrap_ci(
    x: ArrayLike,
    *,
    stat=iqm,
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of ``stat`` over the values ``x`` (seeds).

    :param x: per-seed values ``(n,)``.
    :param stat: the statistic of one resample (default :func:`iqm`).
    :param n_boot: number of resamples.
    :param confidence: coverage of the interval.
    :param seed: seed of the resampling generator.
    :returns: ``(low, high)``; both equal the value itself when ``n == 1``.
    """
    a = np.asarray(x, dtype=float).ravel()
    if a.size == 0:
        return float("nan"), float("nan")
    if a.size == 1:
        return float(a[0]), float(a[0])
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, size=(n_boot, a.size))
    stats = np.array([stat(a[i]) for i in idx])
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(stats, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def summarize(x: ArrayLike, *, seed: int = 0) -> dict[str, Any]:
    """``{"per_seed": [...], "iqm": v, "ci95": [lo, hi]}`` of per-seed values."""
    a = np.asarray(x, dtype=float).ravel()
    lo, hi = bootstrap_ci(a, seed=seed)
    return {"per_seed": [float(v) for v in a], "iqm": iqm(a), "ci95": [lo, hi]}


def improvement_scores(x: ArrayLike, y: ArrayLike, *, tie_tol: float = 1e-9) -> np.ndarray:
    """Per-pair score of "x beats y": 1 where ``x_i > y_i``, 0.5 on a tie (``|x_i - y_i| <=
    tie_tol``), 0 where ``x_i < y_i``. Shapes ``(n,)`` and ``(n,)`` -> ``(n,)``."""
    a = np.asarray(x, dtype=float).ravel()
    b = np.asarray(y, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"improvement_scores: x has {a.size} values and y {b.size}; pair them")
    d = a - b
    return np.where(np.abs(d) <= tie_tol, 0.5, (d > 0).astype(float))


def probability_of_improvement(
    x: ArrayLike,
    y: ArrayLike,
    *,
    tie_tol: float = 1e-9,
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """P(X > Y) over *paired* values (e.g. two planners' J on the same cases), ties counted as
    1/2, with a percentile bootstrap interval over the pairs.

    rliable's probability of improvement compares every run of one algorithm with every run of
    the other (a Mann-Whitney statistic); here each case is one pair, so the estimate is the
    mean of :func:`improvement_scores` and the bootstrap resamples whole pairs.

    :param x: values of the candidate ``(n,)``.
    :param y: values of the baseline on the same items ``(n,)``.
    :returns: ``(low, estimate, high)``; all ``nan`` when ``n == 0``.
    """
    s = improvement_scores(x, y, tie_tol=tie_tol)
    if s.size == 0:
        nan = float("nan")
        return nan, nan, nan
    lo, hi = bootstrap_ci(s, stat=np.mean, n_boot=n_boot, confidence=confidence, seed=seed)
    return lo, float(s.mean()), hi
