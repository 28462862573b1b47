"""``exact``'s reference and replay: the DP over joint states that the tests compare the
program with on small frames, and the replay of a plan through :class:`SwarmBatch` that every
returned plan's ``objective_j`` comes from (see :mod:`planner.exact.planner`)."""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import NDArray

from planner.base import Planner
from sim.core import SwarmBatch

__all__ = ["clone_envs", "replay", "solve_dp"]


def clone_envs(core: SwarmBatch, idx: NDArray[np.int64]) -> SwarmBatch:
    """A new SwarmBatch whose env k is a copy of ``core``'s env ``idx[k]``."""
    return core.clone(idx)


# ---------------------------------------------------------------------------- reference DP
def _keys(core: SwarmBatch) -> list[bytes]:
    parts = [
        core.pos,
        np.round(core.time_used_s, 6),
        np.round(core.battery_j, 3),
        core.remaining,
        core.covered,
        core.done[:, None],
        core.active,
    ]
    rows = np.concatenate([p.astype(np.float64).reshape(core.B, -1) for p in parts], axis=1)
    return [r.tobytes() for r in rows]


def solve_dp(
    core: SwarmBatch, b: int = 0, *, max_states: int = 200_000
) -> tuple[list[NDArray[np.int64]], float] | None:
    """Optimal joint moves from env ``b``'s state to the end of its frame, and their return;
    ``None`` when a level would hold more than ``max_states`` states (the tests' reference)."""
    level = clone_envs(core, np.array([b]))
    value = np.zeros(1)
    history: list[tuple[NDArray[np.int64], NDArray[np.int64]]] = []  # per level: parent, action
    U = core.U
    while not level.done.all():
        act_u = [u for u in range(U) if level.active[:, u].any()]
        joint = np.array(list(itertools.product(range(5), repeat=len(act_u))), dtype=np.int64)
        n, J = level.B, len(joint)
        if n * J > 4 * max_states:
            return None
        parent = np.repeat(np.arange(n), J)
        child = clone_envs(level, parent)
        acts = np.zeros((n * J, U), dtype=np.int64)
        acts[:, act_u] = np.tile(joint, (n, 1))
        done = level.done[parent]
        keep = ~done | (np.tile(np.arange(J), n) == 0)
        acts[done] = 0
        before = child.blocked_count.sum(axis=1)
        r, res = child.step(acts)
        gain = r.sum(axis=1)
        legal = keep & (child.blocked_count.sum(axis=1) == before)
        cand = np.flatnonzero(legal)
        val = value[parent[cand]] + gain[cand]
        best: dict[bytes, int] = {}
        keys = _keys(clone_envs(child, cand))
        for k, key in enumerate(keys):
            j = best.get(key)
            if j is None or val[k] > val[j] + 1e-12:
                best[key] = k
        sel = np.array(sorted(best.values()), dtype=np.int64)
        if len(sel) > max_states:
            return None
        chosen = cand[sel]
        history.append((parent[chosen], acts[chosen]))
        level = clone_envs(child, chosen)
        value = val[sel]
    k = int(np.argmax(value))
    best_value = float(value[k])
    seq: list[NDArray[np.int64]] = []
    for parent, acts in reversed(history):
        seq.append(acts[k])
        k = int(parent[k])
    return seq[::-1], best_value


# ---------------------------------------------------------------------------- replay
def replay(core: SwarmBatch, b: int, seq: list[NDArray[np.int64]]) -> tuple[float, int, SwarmBatch]:
    """J of the joint actions ``seq`` (each ``(U,)``) flown from env ``b``'s state to the end
    of the frame (hovers after ``seq`` runs out); returns J, the blocked moves, the final core."""
    c = clone_envs(core, np.array([b]))
    ret = 0.0
    k = 0
    while not c.done[0]:
        a = seq[k] if k < len(seq) else np.zeros(c.U, dtype=np.int64)
        r, _ = c.step(np.asarray(a, dtype=np.int64)[None])
        ret += float(r.sum())
        k += 1
    return ret, int(c.blocked_count[0].sum() - core.blocked_count[b].sum()), c


def _rollout(core: SwarmBatch, b: int, planner: Planner) -> list[NDArray[np.int64]]:
    c = clone_envs(core, np.array([b]))
    planner.begin_frame(c)
    seq: list[NDArray[np.int64]] = []
    while not c.done[0]:
        a = planner.actions(c)
        seq.append(np.asarray(a[0], dtype=np.int64).copy())
        c.step(a)
    return seq
