"""Aggregate statistics over seeds, as rliable (Agarwal et al. 2021) recommends.

Results are kept as per-seed arrays; the point estimate is the interquartile mean (IQM) and the
interval a percentile bootstrap over seeds. Every resampling draws from a seeded
``np.random.Generator``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["iqm", "bootstrap_ci", "summarize"]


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
