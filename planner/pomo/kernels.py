"""Compiled inner loops of the pomo rollout (numba, cached on disk): the in-order masked
decision of :func:`planner.pomo.net.decide_in_order`, the input planes and features of
:meth:`planner.pomo.net.CellTables.features`, and the stem's im2col of
:mod:`planner.pomo.fused`.

Why compiled: UAVs decide in index order (a UAV's collision mask depends on where the earlier
ones went), so the decision is a loop over U whatever the vectorisation over envs; in numpy
each UAV costs about ten array operations of a few microseconds of dispatch each, a sizeable
part of a small grid's plan. The kernel does the same arithmetic in the same order (the same
float64 sums, the first of equal scores wins as in ``argmax``), so the moves are identical.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "decide_kernel",
    "features_kernel",
    "stem_cols_kernel",
    "relu_cols_kernel",
    "pool_residual_kernel",
    "readout_rows_kernel",
    "head_first_kernel",
    "head_last_kernel",
]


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


@njit(cache=True)
def stem_cols_kernel(
    x,  # (N, C, n) float32 planes in the grid's orientation
    views,  # (N,) int64 symmetry id of each env
    fwd,  # (8, n) int64: transformed cell j of view k is cell fwd[k, j] of the grid
    taps,  # (n, 9) int64: cell read by each 3x3 tap of each cell, -1 in the padding
    out,  # (N * n, 9 * C) float32 out: row i * n + j, column t * C + c
):
    """The stem's im2col on each env's transformed map: ``out[i * n + j, t * C + c]`` is plane
    c of the cell that tap t of cell j of the transformed map reads (0 off the grid)."""
    N, C, n = x.shape
    for i in range(N):
        k = views[i]
        for j in range(n):
            row = i * n + j
            for t in range(9):
                s = taps[j, t]
                if s < 0:
                    for c in range(C):
                        out[row, t * C + c] = 0.0
                else:
                    src = fwd[k, s]
                    for c in range(C):
                        out[row, t * C + c] = x[i, c, src]


@njit(cache=True)
def _im2col_env(h, i, n, taps, cols):
    """Env i's rows of the im2col of ``h (N * n, F)``: ``cols[i * n + j, t * F + f]`` is
    feature f of the cell tap t of cell j reads (``taps (n, 9)``, -1: the zero padding)."""
    F = h.shape[1]
    for j in range(n):
        row = i * n + j
        for t in range(9):
            s = taps[j, t]
            if s < 0:
                for f in range(F):
                    cols[row, t * F + f] = 0.0
            else:
                src = i * n + s
                for f in range(F):
                    cols[row, t * F + f] = h[src, f]


@njit(cache=True)
def relu_cols_kernel(
    h,  # (N * n, F) float32, made ReLU(h) in place
    n,  # cells per env
    taps,  # (n, 9) int64 taps of the next conv, or shape (0, 9): no im2col
    cols,  # (N * n, 9 F) float32 out: the next conv's im2col
):
    """The stem's ReLU and the first conv's im2col (:func:`_im2col_env`)."""
    M, F = h.shape
    for r in range(M):
        for f in range(F):
            if not h[r, f] > 0.0:
                h[r, f] = 0.0
    if taps.shape[0] > 0:
        for i in range(M // n):
            _im2col_env(h, i, n, taps, cols)


@njit(cache=True)
def pool_residual_kernel(
    y,  # (N * n, F) float32: a trunk layer's conv output, bias included; becomes the output
    body,  # (N * n, F) float32: the layer's input features
    wg,  # (2F, F) float32: the global layer's weight, transposed
    bg,  # (F,) float32
    n,  # cells per env
    taps,  # (n, 9) int64 taps of the next conv, or shape (0, 9): no im2col
    cols,  # (N * n, 9 F) float32 out: the next conv's im2col
):
    """The rest of a trunk layer (:meth:`planner.pomo.net.PomoNet.trunk`) after its conv, in
    place in ``y``: per env the mean and the max of ``y`` over the cells through the global
    linear layer, added at every cell with the residual, then ReLU: ``relu(y + body + g)``;
    then the next conv's im2col of the result (:func:`_im2col_env`)."""
    M, F = y.shape
    N = M // n
    pooled = np.empty(2 * F, dtype=np.float32)
    g = np.empty(F, dtype=np.float32)
    for i in range(N):
        for f in range(F):
            pooled[f] = 0.0
            pooled[F + f] = -np.inf
        for j in range(n):
            r = i * n + j
            for f in range(F):
                v = y[r, f]
                pooled[f] += v
                if v > pooled[F + f]:
                    pooled[F + f] = v
        for f in range(F):
            pooled[f] = pooled[f] / np.float32(n)
            g[f] = bg[f]
        for k in range(2 * F):
            pk = pooled[k]
            for f in range(F):
                g[f] += pk * wg[k, f]
        for j in range(n):
            r = i * n + j
            for f in range(F):
                v = y[r, f] + body[r, f] + g[f]
                y[r, f] = v if v > 0.0 else np.float32(0.0)
        if taps.shape[0] > 0:
            _im2col_env(y, i, n, taps, cols)


@njit(cache=True)
def readout_rows_kernel(
    flat,  # (N * n, F) float32: the trunk's output, env i's transformed map in rows i * n ..
    inv,  # (8, n) int64: cell j of the grid is cell inv[k, j] of view k's map
    views,  # (N,) int64
    pos,  # (N, U) int64
    tgt,  # (N, U, A) int64
    own,  # (N * U, F) float32 out: the features of each UAV's own cell
    tcell,  # (N * U * A, F) float32 out: the features of each action's target cell
):
    """The cells the readout reads, looked up in each env's transformed map."""
    N, U = pos.shape
    A = tgt.shape[2]
    F = flat.shape[1]
    n = inv.shape[1]
    for i in range(N):
        k = views[i]
        for u in range(U):
            src = i * n + inv[k, pos[i, u]]
            r = i * U + u
            for f in range(F):
                own[r, f] = flat[src, f]
            for a in range(A):
                src = i * n + inv[k, tgt[i, u, a]]
                q = r * A + a
                for f in range(F):
                    tcell[q, f] = flat[src, f]


@njit(cache=True)
def head_first_kernel(
    p_own,  # (R, H) float32: own-cell features times the own block of the first weight
    p_tgt,  # (R * 5, H) float32: target-cell features times the target block
    uav_f,  # (R, 3) float32
    act_f,  # (R * 5, 5) float32
    w_u,  # (3, H) float32
    w_a,  # (5, H) float32
    b1,  # (H,) float32
    out,  # (R * 5, H) float32 out
):
    """The readout's first layer and its ReLU (:meth:`planner.pomo.net.PomoNet.readout_rows`):
    per UAV row r and action a, ``relu(p_tgt + act_f w_a + p_own + uav_f w_u + b1)``."""
    R, H = p_own.shape
    n_u = uav_f.shape[1]
    n_a = act_f.shape[1]
    A = p_tgt.shape[0] // R
    base = np.empty(H, dtype=np.float32)
    for r in range(R):
        for h in range(H):
            base[h] = p_own[r, h] + b1[h]
        for k in range(n_u):
            uk = uav_f[r, k]
            for h in range(H):
                base[h] += uk * w_u[k, h]
        for a in range(A):
            q = r * A + a
            for h in range(H):
                out[q, h] = p_tgt[q, h]
            for k in range(n_a):
                ak = act_f[q, k]
                for h in range(H):
                    out[q, h] += ak * w_a[k, h]
            for h in range(H):
                v = out[q, h] + base[h]
                out[q, h] = v if v > 0.0 else np.float32(0.0)


@njit(cache=True)
def head_last_kernel(
    z,  # (Q, H) float32: the second layer's output before its ReLU
    w3,  # (H,) float32
    b3,  # float
    out,  # (Q,) float32 out
):
    """The readout's last two steps: ReLU, then the score ``relu(z) . w3 + b3``."""
    Q, H = z.shape
    for q in range(Q):
        s = np.float32(0.0)
        for h in range(H):
            v = z[q, h]
            if v > 0.0:
                s += v * w3[h]
        out[q] = s + np.float32(b3)
