"""Compiled inner loop of the pomo rollout (numba, cached on disk): the in-order masked
decision of :func:`planner.pomo_net.decide_in_order`.

Why compiled: UAVs decide in index order (a UAV's collision mask depends on where the earlier
ones went), so the decision is a loop over U whatever the vectorisation over envs; in numpy
each UAV costs about ten array operations of a few microseconds of dispatch each, a sizeable
part of a small grid's plan. The kernel does the same arithmetic in the same order (the same
float64 sums, the first of equal scores wins as in ``argmax``), so the moves are identical.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["decide_kernel"]


@njit(cache=True)
def decide_kernel(
    scores_f32,  # (B, U, 5) float32 logits
    noise,  # (B, U, 5) float64 Gumbel noise, or shape (0, 0, 0) for none
    pos,  # (B, U) int64, >= 0
    active,  # (B, U) bool
    done,  # (B,) bool
    occupancy,  # (B, n_cells) int64, copied by the caller (updated here)
    target,  # (n_cells, 5) int64
    legal,  # (n_cells, 5) bool
    seconds,  # (n_cells, 5) float64
    time_used_s,  # (B, U) float64
    t_max_s,
    actions,  # (B, U) int64 out
    masks,  # (B, U, 5) bool out
):
    B, U, A = scores_f32.shape
    use_noise = noise.shape[0] > 0
    limit = t_max_s + 1e-9
    for b in range(B):
        for u in range(U):
            actions[b, u] = 0
            if done[b] or not active[b, u]:
                for a in range(A):
                    masks[b, u, a] = False
                continue
            p = pos[b, u]
            best = -np.inf
            best_a = 0
            for a in range(A):
                if a == 0:
                    ok = True
                else:
                    ok = (
                        legal[p, a]
                        and time_used_s[b, u] + seconds[p, a] <= limit
                        and occupancy[b, target[p, a]] == 0
                    )
                masks[b, u, a] = ok
                if ok:
                    if use_noise:
                        v = np.float64(scores_f32[b, u, a]) + noise[b, u, a]
                    else:
                        v = np.float64(scores_f32[b, u, a])
                    if v > best:
                        best = v
                        best_a = a
            actions[b, u] = best_a
            if best_a != 0:
                occupancy[b, p] -= 1
                occupancy[b, target[p, best_a]] += 1
