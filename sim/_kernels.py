"""Compiled inner loops of :mod:`sim.core` (numba, cached on disk).

Why compiled loops instead of whole-array numpy: UAVs move *in index order* within a slot (a
UAV's collision check depends on where the earlier ones went), so the step is a loop over U
whatever the vectorisation over B; in numpy each of its ~50 array operations costs a
microsecond or more of dispatch even for one env, which caps a single environment at a few
thousand steps per second. One kernel serves the single env (B = 1) and the batched form, so
both run exactly the same arithmetic. The equations themselves stay in :mod:`sim.channel` and
:mod:`sim.energy`; the kernels only read the per-cell tables built from them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "move_uav_kernel",
    "step_moves_kernel",
    "end_slot_kernel",
    "observe_kernel",
    "action_mask_kernel",
]


@njit(cache=True)
def move_uav_kernel(
    u,
    actions,  # (B,) int64
    active,  # (B, U) bool
    done,  # (B,) bool
    pos,  # (B, U) int64
    move_target,  # (n_cells, 5) int64
    occupancy,  # (B, n_cells) int64
    move_s,  # (n_cells, 5) float: tau + D_data of a legal move (hover: hover_s)
    move_e,  # (n_cells, 5) float: eq. (12) of a legal move (hover: P_oper hover_s)
    cell_ok,  # (n_cells,) bool: eqs. (6) and (7) hold in the cell
    cell_data_s,  # (n_cells,)
    t_max_s,
    time_used_s,  # (B, U)
    data_s,  # (B, U)
    energy_j,  # (B, U)
    energy_strategic_j,  # (B, U)
    energy_non_strategic_j,  # (B, U)
    battery_j,  # (B, U)
    blocked_count,  # (B, U)
    visits,  # (B, n_cells)
    covered,  # (B, n_cells) bool
    remaining,  # (B, n_cells)
    remaining_total,  # (B,)
    strategic,  # (B, n_cells) bool
    weights,  # (5,): valid, penalty, energy, strategic, coverage
    energy_ref_j,
    out_reward,  # (B,)
):
    hover_e = move_e[0, 0]
    hover_s = move_s[0, 0]
    for b in range(pos.shape[0]):
        out_reward[b] = 0.0
        if done[b] or not active[b, u]:
            continue
        p = pos[b, u]
        a = actions[b]
        ok = False
        blocked = False
        t = p
        if a != 0:
            t = move_target[p, a]
            if t < 0 or occupancy[b, t] > 0:
                blocked = True
            elif (not cell_ok[t]) or time_used_s[b, u] + move_s[t, a] > t_max_s + 1e-9:
                blocked = True
            else:
                ok = True
        if ok:
            e = move_e[t, a]
            dt = move_s[t, a]
            spent = t
        else:
            e = hover_e
            dt = hover_s
            spent = p
        time_used_s[b, u] += dt
        energy_j[b, u] += e
        battery_j[b, u] -= e
        strat = strategic[b, spent]
        if strat:
            energy_strategic_j[b, u] += e
        else:
            energy_non_strategic_j[b, u] += e
        r = -weights[2] * e / energy_ref_j
        if blocked:
            blocked_count[b, u] += 1
            r -= weights[1]
        else:
            r += weights[0]
        if ok:
            data_s[b, u] += cell_data_s[t]
            occupancy[b, p] -= 1
            occupancy[b, t] += 1
            pos[b, u] = t
            visits[b, t] += 1
            if not covered[b, t]:
                covered[b, t] = True
                if not strat:
                    r += weights[4]
            if remaining[b, t] > 0:
                remaining[b, t] -= 1
                remaining_total[b] -= 1
                r += weights[3] / (1.0 + remaining_total[b])
        out_reward[b] = r


@njit(cache=True)
def step_moves_kernel(
    actions,  # (B, U) int64
    active, done, pos, move_target, occupancy, move_s, move_e, cell_ok, cell_data_s, t_max_s,
    time_used_s, data_s, energy_j, energy_strategic_j, energy_non_strategic_j, battery_j,
    blocked_count, visits, covered, remaining, remaining_total, strategic, weights, energy_ref_j,
    out_rewards,  # (B, U)
):  # fmt: skip
    """Every UAV's move of one slot, in index order: :func:`move_uav_kernel` for u = 0..U-1
    (one call instead of U, the same arithmetic)."""
    for u in range(actions.shape[1]):
        move_uav_kernel(
            u, actions[:, u], active, done, pos, move_target, occupancy, move_s, move_e, cell_ok,
            cell_data_s, t_max_s, time_used_s, data_s, energy_j, energy_strategic_j,
            energy_non_strategic_j, battery_j, blocked_count, visits, covered, remaining,
            remaining_total, strategic, weights, energy_ref_j, out_rewards[:, u],
        )  # fmt: skip


@njit(cache=True)
def end_slot_kernel(
    live,  # (B,) bool: envs that flew this slot (slot already advanced, events applied)
    slot,  # (B,) int64
    n_frame_slots,  # M
    active,  # (B, U) bool
    remaining_total,  # (B,) int64
    covered,  # (B, n_cells) bool
    time_used_s,  # (B, U)
    min_move_s,
    t_max_s,
    w_unmet,
    hover_r,  # reward of one legal hover (the early end's bonus per UAV and slot left)
    done,  # (B,) bool, updated
    terminal,  # (B, U) out: end-of-frame reward
    term,  # (B,) bool out
    trunc,  # (B,) bool out
):
    """The end-of-slot tests of :meth:`sim.core.SwarmBatch.end_slot` (module docstring of
    sim.core, step 4), env by env: the frame truncates at M slots, terminates when the mission is
    complete or no UAV can act; an ending env pays the unmet penalty and an early end the legal
    hovers of the slots left."""
    B, U = active.shape
    C = covered.shape[1]
    for b in range(B):
        trunc[b] = live[b] and slot[b] >= n_frame_slots
        n_act = 0
        can_act = False
        for u in range(U):
            if active[b, u]:
                n_act += 1
                if time_used_s[b, u] + min_move_s <= t_max_s:
                    can_act = True
        complete = remaining_total[b] == 0
        if complete:
            for c in range(C):
                if not covered[b, c]:
                    complete = False
                    break
        term[b] = live[b] and (complete or n_act == 0 or not can_act) and not trunc[b]
        ending = term[b] or trunc[b]
        pen = w_unmet * remaining_total[b] / max(n_act, 1) if ending else 0.0
        bonus = max(n_frame_slots - slot[b], 0) * hover_r if term[b] else 0.0
        v = bonus - pen
        for u in range(U):
            terminal[b, u] = v if active[b, u] else 0.0
        if ending:
            done[b] = True


@njit(cache=True)
def observe_kernel(
    out,  # (B, U, 7, n_cells) float32
    active,
    pos,
    occupancy,
    remaining,
    demand,  # (B, n_cells): remaining is scaled by each env's largest demand
    strategic,
    covered,
    time_used_s,
    t_max_s,
    slot,
    n_slots,
    battery_j,
    battery_full_j,
    only_u,  # -1: every UAV; else only that slot (others untouched)
):
    B, U, C, N = out.shape
    for b in range(B):
        frame_left = 1.0 - slot[b] / n_slots
        max_demand = 1.0
        for c in range(demand.shape[1]):
            if demand[b, c] > max_demand:
                max_demand = demand[b, c]
        for u in range(U):
            if only_u >= 0 and u != only_u:
                continue
            if not active[b, u]:
                for k in range(C):
                    for c in range(N):
                        out[b, u, k, c] = 0.0
                continue
            tl = 1.0 - time_used_s[b, u] / t_max_s
            if frame_left < tl:
                tl = frame_left
            tl = min(max(tl, 0.0), 1.0)
            el = min(max(battery_j[b, u] / battery_full_j, 0.0), 1.0)
            me = pos[b, u]
            for c in range(N):
                own = 1.0 if c == me else 0.0
                out[b, u, 0, c] = own
                out[b, u, 1, c] = (1.0 if occupancy[b, c] > 0 else 0.0) - own
                out[b, u, 2, c] = remaining[b, c] / max_demand
                out[b, u, 3, c] = 1.0 if strategic[b, c] else 0.0
                out[b, u, 4, c] = 1.0 if covered[b, c] else 0.0
                out[b, u, 5, c] = tl
                out[b, u, 6, c] = el


@njit(cache=True)
def action_mask_kernel(
    out, active, pos, move_target, occupancy, move_s, cell_ok, time_used_s, t_max_s
):
    """out (B, U, 5) bool: moves legal now (ignores UAVs moving earlier in the same slot)."""
    B, U, A = out.shape
    for b in range(B):
        for u in range(U):
            if not active[b, u]:
                for a in range(A):
                    out[b, u, a] = False
                continue
            p = pos[b, u]
            out[b, u, 0] = True
            for a in range(1, A):
                t = move_target[p, a]
                out[b, u, a] = (
                    t >= 0
                    and occupancy[b, t] == 0
                    and cell_ok[t]
                    and time_used_s[b, u] + move_s[t, a] <= t_max_s + 1e-9
                )


def warm_up() -> None:
    """Compile (or load from the on-disk cache) every kernel once."""
    B, U, N = 1, 1, 1
    z = np.zeros
    move_uav_kernel(
        0, z(B, np.int64), np.ones((B, U), np.bool_), z(B, np.bool_), z((B, U), np.int64),
        np.full((N, 5), -1, np.int64), z((B, N), np.int64), z((N, 5)), z((N, 5)), np.ones(N, np.bool_),
        z(N), 1.0, z((B, U)), z((B, U)), z((B, U)), z((B, U)), z((B, U)), z((B, U)), z((B, U), np.int64),
        z((B, N), np.int64), z((B, N), np.bool_), z((B, N), np.int64), z(B, np.int64), z((B, N), np.bool_),
        z(5), 1.0, z(B),
    )  # fmt: skip
    step_moves_kernel(
        z((B, U), np.int64), np.ones((B, U), np.bool_), z(B, np.bool_), z((B, U), np.int64),
        np.full((N, 5), -1, np.int64), z((B, N), np.int64), z((N, 5)), z((N, 5)), np.ones(N, np.bool_),
        z(N), 1.0, z((B, U)), z((B, U)), z((B, U)), z((B, U)), z((B, U)), z((B, U)), z((B, U), np.int64),
        z((B, N), np.int64), z((B, N), np.bool_), z((B, N), np.int64), z(B, np.int64), z((B, N), np.bool_),
        z(5), 1.0, z((B, U)),
    )  # fmt: skip
    end_slot_kernel(
        np.ones(B, np.bool_), z(B, np.int64), 1, np.ones((B, U), np.bool_), z(B, np.int64),
        z((B, N), np.bool_), z((B, U)), 1.0, 1.0, 1.0, 1.0, z(B, np.bool_), z((B, U)),
        z(B, np.bool_), z(B, np.bool_),
    )  # fmt: skip
