"""``exact``'s searches over the walk relaxation (:class:`planner.exact.bounds._WalkRelaxation`):
relaxed walks flown as plans (:func:`_walks_to_seq`), the entry-profile ladder
(:func:`_ladder`: the best walks by their distance from a frame without a wasted move, each
scheduled exactly, and the bound they prove), and the walk LNS (:func:`_walk_lns`); see
:mod:`planner.exact.planner` for how the solve uses them."""

from __future__ import annotations

import logging
import math
import time

import numpy as np
from numpy.typing import NDArray

from planner.exact.bounds import PROOF_REL_GAP, _WalkRelaxation
from planner.exact.dp import clone_envs, replay
from planner.exact.model import _Program
from planner.exact.plans import hint_from_seq, realise

__all__ = ["LADDER_MAX_DISTANCE", "need_profile", "counts_of_seq"]

log = logging.getLogger(__name__)


def _walks_to_seq(prog: _Program, walks: dict[int, list[int]]) -> list[NDArray[np.int64]]:
    """Fly each walk one move per slot from the UAV's first slot; a UAV whose next cell is
    held at its turn (the core's collision rule) waits a slot instead; then hovers."""
    fs, tgt = prog.fs, prog.model.move_target
    c = clone_envs(prog.core, np.array([prog.b]))
    nxt = {u: 1 for u in walks}
    seq: list[NDArray[np.int64]] = []
    for tau in range(fs.H):
        if c.done[0]:
            break
        a = np.zeros(c.U, dtype=np.int64)
        occ = {int(p) for p in c.pos[0] if p >= 0}
        for u in fs.flying[tau]:
            p = int(c.pos[0, u])
            walk = walks.get(u, [])
            if walk and fs.t_in[u] == tau and walk[0] != p:
                walk = walks[u] = []  # launched elsewhere than the walk assumed
            occ.discard(p)
            k = nxt.get(u, 1)
            if k < len(walk) and walk[k] not in occ:
                a[u] = next(x for x in range(1, 5) if tgt[p, x] == walk[k])
                nxt[u] = k + 1
                occ.add(walk[k])
            else:
                occ.add(p)
        seq.append(a)
        c.step(a[None])
    return seq


def _meets(j: float, bound_j: float, prog: _Program) -> bool:
    """Whether a plan of replayed J ``j`` proves itself optimal against ``bound_j``."""
    return j >= bound_j - 2 * prog.err - 1e-9 or bound_j - j <= PROOF_REL_GAP * abs(j)


def need_profile(prog: _Program) -> dict[int, int]:
    """The entries per cell of a frame without a wasted move: one for each cell not yet
    covered (a start cell included), the unmet demand for a strategic cell, none elsewhere."""
    core, b = prog.core, prog.b
    reach = {c for (_u, _tau, c) in prog.enter}
    need = {}
    for c in reach:
        if core.strategic[b, c]:
            need[c] = int(core.remaining[b, c])
        elif not core.covered[b, c] and core.w.coverage > 0:
            need[c] = 1
    return need


#: the entry-profile ladder's largest L1 distance from the frame without a wasted move
LADDER_MAX_DISTANCE = 2


def _ladder(
    prog: _Program,
    bound_j: float,
    cands: dict[str, list[NDArray[np.int64]]],
    notes: list[str],
    deadline: float,
    workers: int,
    step_s: float,
) -> float:
    """The entry-profile ladder: search the walks by their distance k = 0, 1, 2 from the
    profile of a frame without a wasted move (:func:`need_profile`), best first.

    For each k the walk relaxation restricted to distance <= k gives its best walks; they are
    scheduled exactly (:func:`planner.exact.plans.realise`); walks that cannot be scheduled are excluded
    and the next best are tried. A scheduled plan joins ``cands``; once one meets the bound the
    ladder stops. When the distance-k walks are used up -- the restricted relaxation is
    infeasible, every exclusion on the way proven (unschedulable) or a plan that was kept --
    every better plan lies at distance >= k + 1, and the relaxation restricted to that gives a
    new valid bound (never below the best plan found). Returns the bound, maybe lowered.
    """
    core, b = prog.core, prog.b
    need = need_profile(prog)
    excluded: list[dict[tuple[int, int, int], int]] = []
    best_j = max((replay(core, b, s)[0] for s in cands.values()), default=-math.inf)
    if _meets(best_j, bound_j, prog):
        return bound_j
    # each relaxation solve gets at most step_s: one that finds nothing in that time ends the
    # ladder (a large frame), leaving the time to the searches after it
    for k in range(LADDER_MAX_DISTANCE + 1):
        rk = _WalkRelaxation(prog)
        rk.add_distance(need, hi=k)
        for ex in excluded:
            rk.exclude_counts(ex)
        used_up = False
        proven_only = True
        while True:
            left = deadline - time.perf_counter()
            if left < 0.5:
                break
            t0 = time.perf_counter()
            rk.solve(min(left, step_s), workers, interleave=False)
            log.debug(
                "ladder k=%d: relaxation %.1f s, value %s, infeasible %s",
                k,
                time.perf_counter() - t0,
                rk.value_j,
                rk.infeasible,
            )
            if rk.infeasible:
                used_up = True
                break
            if not rk.counts:
                break
            seq = realise(prog, rk.counts, min(10.0, left))
            log.debug(
                "ladder k=%d: scheduled %s (unschedulable %s)",
                k,
                seq is not None,
                prog.unschedulable,
            )
            if seq is not None:
                j, blocked, _ = replay(core, b, seq)
                if not blocked:
                    cands[f"ladder-{k}"] = seq
                    best_j = max(best_j, j)
                    if _meets(best_j, bound_j, prog):
                        notes.append(
                            f"entry-profile ladder: a plan at distance {k} meets the bound"
                        )
                        return bound_j
                else:
                    proven_only = False
            elif not prog.unschedulable:
                proven_only = False
            excluded.append(dict(rk.counts))
            rk.exclude_counts(rk.counts)
        if not (used_up and proven_only):
            break
        # every plan better than best_j lies at distance >= k + 1
        rb = _WalkRelaxation(prog)
        rb.add_distance(need, lo=k + 1)
        left = deadline - time.perf_counter()
        if left < 0.5:
            break
        nb, _ = rb.solve(min(left, max(2.0, 0.25 * left)), workers)
        if rb.infeasible:
            nb = best_j
        if nb is not None and best_j > -math.inf:
            nb = max(nb, best_j)
            if nb < bound_j:
                notes.append(f"entry-profile ladder: distance >= {k + 1}, bound {nb:.6f}")
                bound_j = nb
                prog.cap_objective(bound_j)
        if _meets(best_j, bound_j, prog):
            return bound_j
    return bound_j


def counts_of_seq(prog: _Program, seq: list[NDArray[np.int64]]) -> dict[tuple[int, int, int], int]:
    """The move counts ((u, cell, action) -> times) of a plan as the core flies it."""
    fixed = hint_from_seq(prog, seq)
    if fixed is None:
        return {}
    key_of = {v.index: k for k, v in prog.y.items()}
    counts: dict[tuple[int, int, int], int] = {}
    for v in fixed:
        k = key_of.get(v.index)
        if k is not None and k[3]:
            counts[(k[0], k[2], k[3])] = counts.get((k[0], k[2], k[3]), 0) + 1
    return counts


#: UAVs re-planned together in one neighbourhood of the walk LNS
LNS_GROUP = 3


def _walk_lns(
    prog: _Program,
    bound_j: float,
    cands: dict[str, list[NDArray[np.int64]]],
    notes: list[str],
    deadline: float,
    step_s: float,
) -> None:
    """Large-neighbourhood search over walks: from the best plan of ``cands``, re-plan the walks
    of :data:`LNS_GROUP` UAVs near each other in the walk relaxation with every other UAV's
    move counts fixed (a small model, warm-started from the plan), schedule the new counts
    exactly in the program and keep the plan when it is better; the group's first UAV goes
    round the swarm. A primal heuristic: the bound is not touched. Adds ``cands["walk-lns"]``."""
    cp = prog.cp
    core, b, fs = prog.core, prog.b, prog.fs
    scored = [(replay(core, b, s)[0], s) for s in cands.values()]
    if not scored:
        return
    best_j, seq = max(scored, key=lambda t: t[0])
    if _meets(best_j, bound_j, prog):
        return
    relax = _WalkRelaxation(prog)
    n_vars = len(relax.md.proto.variables)
    cols = prog.model.cols
    rng = np.random.default_rng(0)
    uavs = list(fs.uavs)
    tgt = prog.model.move_target
    full: list[int] | None = None
    counts: dict[tuple[int, int, int], int] = {}
    tried = improved = since = 0
    # a group of the whole swarm is one neighbourhood; otherwise stop after two rounds in vain
    rounds = 1 if len(uavs) <= LNS_GROUP else 2 * len(uavs)
    while deadline - time.perf_counter() > step_s and since < rounds:
        since += 1
        if full is None:  # the current plan as a full assignment of the relaxation
            counts = counts_of_seq(prog, seq)
            full = relax.assignment_of(counts, step_s)
            if full is None:
                break
        u0 = uavs[tried % len(uavs)]
        tried += 1
        cells: dict[int, set[int]] = {u: {fs.start.get(u, -1)} - {-1} for u in uavs}
        for (u, i, a), k in counts.items():
            if k:
                cells[u].update((i, int(tgt[i, a])))
        near = {
            u: min(
                abs(p // cols - q // cols) + abs(p % cols - q % cols)
                for p in cells[u0] or {0}
                for q in cells[u] or {0}
            )
            + 0.5 * rng.random()
            for u in uavs
            if u != u0
        }
        group = {u0, *sorted(near, key=near.__getitem__)[: LNS_GROUP - 1]}
        md = relax.md.clone()
        md.clear_hints()
        for i in range(n_vars):
            md.add_hint(md.get_int_var_from_proto_index(i), full[i])
        for (u, i, a), v in relax.n.items():
            if u not in group:
                md.add(md.get_int_var_from_proto_index(v.index) == counts.get((u, i, a), 0))
        s = cp.CpSolver()
        s.parameters.max_time_in_seconds = min(step_s, deadline - time.perf_counter())
        s.parameters.num_workers = 1
        s.parameters.random_seed = 0
        if s.solve(md) not in (cp.OPTIMAL, cp.FEASIBLE):
            continue
        value = relax.const + s.objective_value / prog.scale
        if value <= best_j + 1e-9:
            continue
        new = {
            k: int(s.value(md.get_int_var_from_proto_index(v.index))) for k, v in relax.n.items()
        }
        left = deadline - time.perf_counter()
        sched = realise(prog, {k: n for k, n in new.items() if n}, min(2 * step_s, max(left, 0.2)))
        if sched is None:
            continue
        j, blocked, _ = replay(core, b, sched)
        if blocked or j <= best_j + 1e-9:
            continue
        best_j, seq, full = j, sched, None
        improved += 1
        since = 0
        cands["walk-lns"] = seq
        log.debug("walk LNS: J %.6f after %d neighbourhoods", j, tried)
        if _meets(best_j, bound_j, prog):
            break
    notes.append(f"walk LNS: {improved} better plans in {tried} neighbourhoods")
