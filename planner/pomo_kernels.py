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

__all__ = ["decide_kernel", "features_kernel"]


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


@njit(cache=True)
def features_kernel(
    occupancy,  # (B, n) int64
    remaining,  # (B, n) int64
    covered,  # (B, n) bool
    slot,  # (B,) int64
    pos,  # (B, U) int64, >= 0
    active,  # (B, U) bool
    time_used_s,  # (B, U) float64
    forbidden,  # (n,) float32
    energy_plane,  # (n,) float32
    target,  # (n, 5) int64
    energy,  # (n, 5) float64
    seconds,  # (n, 5) float64
    n_slots,
    t_max_s,
    mean_move_s,
    side_sum,  # rows + cols
    x,  # (B, 9, n) float32 out
    uav_f,  # (B, U, 3) float32 out
    act_f,  # (B, U, 5, 5) float32 out
):
    B, n = occupancy.shape
    U = pos.shape[1]
    for b in range(B):
        frame_left = 1.0 - slot[b] / n_slots
        for k in range(n):
            r = remaining[b, k]
            x[b, 0, k] = 1.0
            x[b, 1, k] = 1.0 if occupancy[b, k] > 0 else 0.0
            x[b, 2, k] = min(r, 5) / 5.0
            x[b, 3, k] = 1.0 if r > 0 else 0.0
            x[b, 4, k] = 1.0 if covered[b, k] else 0.0
            x[b, 5, k] = forbidden[k]
            x[b, 6, k] = frame_left
            x[b, 7, k] = energy_plane[k]
            x[b, 8, k] = 0.0
        for u in range(U):
            p = pos[b, u]
            by_time = max(t_max_s - time_used_s[b, u], 0.0) / mean_move_s
            ml = min(np.float64(n_slots - slot[b]), by_time) * (1.0 if active[b, u] else 0.0)
            if active[b, u]:
                x[b, 8, p] = ml / side_sum
            uav_f[b, u, 0] = ml / side_sum
            uav_f[b, u, 1] = ml / n_slots
            uav_f[b, u, 2] = 1.0 if remaining[b, p] > 0 else 0.0
            for a in range(5):
                t = target[p, a]
                act_f[b, u, a, 0] = 1.0 if a == 0 else 0.0
                act_f[b, u, a, 1] = energy[p, a]
                act_f[b, u, a, 2] = 1.0 if remaining[b, t] > 0 else 0.0
                act_f[b, u, a, 3] = 0.0 if covered[b, t] else 1.0
                act_f[b, u, a, 4] = (t_max_s - time_used_s[b, u] - seconds[p, a]) / t_max_s
