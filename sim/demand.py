"""Strategic demand service: eq. (17) and the metrics the paper reports."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["reward_omega", "demand_satisfaction", "coverage"]


def reward_omega(remaining_demand: ArrayLike, axis: int = -1) -> NDArray[np.float64] | float:
    """Eq. (17): R_Omega = 1 / (1 + sum over strategic locations of phi(t)).

    ``phi(t)`` is read as the demand still *unmet* at time t (after the visit being rewarded),
    so the reward grows as the strategic locations are served and is 1 when all are.
    """
    rem = np.asarray(remaining_demand, dtype=float)
    return 1.0 / (1.0 + np.sum(np.maximum(rem, 0.0), axis=axis))


def demand_satisfaction(
    visits: ArrayLike, demand: ArrayLike, axis: int = -1
) -> NDArray[np.float64] | float:
    """Mean over strategic locations of min(1, visits / demand) (the paper's 96 % at U = 7).

    ``visits`` and ``demand`` have the strategic locations along ``axis``. With no strategic
    location the satisfaction is 1.
    """
    v = np.asarray(visits, dtype=float)
    d = np.asarray(demand, dtype=float)
    if d.shape[axis] == 0:
        return np.ones(np.delete(np.array(v.shape), axis % v.ndim)) if v.ndim > 1 else 1.0
    return np.mean(np.minimum(1.0, v / d), axis=axis)


def coverage(visited: ArrayLike, axis: int = -1) -> NDArray[np.float64] | float:
    """Share of cells visited at least once (``visited`` boolean or counts along ``axis``)."""
    return np.mean(np.asarray(visited) > 0, axis=axis)
