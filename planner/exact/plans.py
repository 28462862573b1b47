"""Plans searched in ``exact``'s program (:class:`planner.exact.model._Program`): a plan's
positions and moves as a hint (:func:`hint_from_seq`) and its completion to a full assignment
(:func:`complete_hint`), a schedule with exactly a relaxation's move counts (:func:`realise`),
and the best plan near a relaxation's walks (:func:`search_near`). Each is a short CP-SAT solve
on a clone of the program; see :mod:`planner.exact.planner` for where each is used."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.exact.dp import clone_envs
from planner.exact.model import _Program

__all__ = ["hint_from_seq", "complete_hint", "realise", "search_near"]


def hint_from_seq(prog: _Program, seq: list[NDArray[np.int64]]) -> dict[Any, int] | None:
    """Positions and arcs of a plan replayed in the core (blocked moves become hovers)."""
    c = clone_envs(prog.core, np.array([prog.b]))
    fixed: dict[Any, int] = {}
    tgt = prog.model.move_target
    for tau in range(prog.fs.H):
        pos0 = c.pos[0].copy()
        for u in prog.fs.flying[tau]:
            if pos0[u] >= 0 and (u, tau, int(pos0[u])) in prog.x:
                fixed[prog.x[(u, tau, int(pos0[u]))]] = 1
        if c.done[0]:
            # the core has ended the frame: the program's UAVs hover from here on (free
            # in the program), so the hint fixes every move and completes at once
            _hover_from(prog, tau, pos0, fixed)
            break
        a = seq[tau] if tau < len(seq) else np.zeros(c.U, dtype=np.int64)
        for u in range(c.U):  # SwarmBatch.step, UAV by UAV, to see moves before leaves
            c.move_uav(u, np.asarray(a[u : u + 1]))
        pos1 = c.pos[0].copy()
        res = c.end_slot()
        del res
        for u in prog.fs.flying[tau]:
            p, q = int(pos0[u]), int(pos1[u])
            act = 0 if q == p else next(k for k in range(1, 5) if tgt[p, k] == q)
            key = (u, tau, p, act)
            if key not in prog.y:
                return None
            fixed[prog.y[key]] = 1
    return fixed


def _hover_from(prog: _Program, tau0: int, pos: NDArray[np.int64], fixed: dict[Any, int]) -> None:
    """Fix a hover for every UAV flying slot tau0 and after at its cell ``pos[u]``."""
    for tau in range(tau0, prog.fs.H):
        for u in prog.fs.flying[tau]:
            p = int(pos[u])
            y, x = prog.y.get((u, tau, p, 0)), prog.x.get((u, tau + 1, p))
            if p < 0 or y is None or x is None:
                continue
            fixed[prog.x[(u, tau, p)]] = 1
            fixed[y] = 1
            fixed[x] = 1


def realise(
    prog: _Program, counts: dict[tuple[int, int, int], int], time_s: float
) -> list[NDArray[np.int64]] | None:
    """A schedule whose moves are exactly ``counts`` ((u, cell, action) -> times), or None;
    ``prog.unschedulable`` says whether None is a proof that no legal plan has them."""
    cp = prog.cp
    prog.unschedulable = False
    sub = prog.m.clone()
    per: dict[tuple[int, int, int], list[Any]] = {}
    for (u, _tau, p, a), v in prog.y.items():
        if a:
            per.setdefault((u, p, a), []).append(v)
    for key, k in counts.items():
        lits = per.get(key, [])
        if k and not lits:
            prog.unschedulable = True
            return None
        if lits:
            sub.add(sum(sub.get_bool_var_from_proto_index(v.index) for v in lits) == k)
    for key, lits in per.items():
        if key not in counts:
            sub.add(sum(sub.get_bool_var_from_proto_index(v.index) for v in lits) == 0)
    sub.clear_objective()
    s = cp.CpSolver()
    s.parameters.max_time_in_seconds = max(time_s, 0.2)
    s.parameters.num_workers = 1
    s.parameters.random_seed = 0
    st = s.solve(sub)
    if st not in (cp.OPTIMAL, cp.FEASIBLE):
        prog.unschedulable = st == cp.INFEASIBLE
        return None
    return prog.seq_from(lambda v: s.boolean_value(v))


def search_near(
    prog: _Program, counts: dict[tuple[int, int, int], int], time_s: float
) -> list[NDArray[np.int64]] | None:
    """The best plan found in ``time_s`` whose UAVs stay on the cells of their relaxed
    walks and the cells next to them (a neighbourhood of the relaxation), or None."""
    cp = prog.cp
    tgt = prog.model.move_target
    near: dict[int, set[int]] = {}
    for (u, i, a), k in counts.items():
        if k:
            near.setdefault(u, set()).update((i, int(tgt[i, a])))
    for cells in near.values():
        cells.update({int(t) for c in list(cells) for t in tgt[c, 1:] if t >= 0})
    sub = prog.m.clone()
    for (u, _tau, c), v in prog.x.items():
        if u in near and c not in near[u] and prog.fs.start.get(u, -1) >= 0:
            sub.add(sub.get_bool_var_from_proto_index(v.index) == 0)
    s = cp.CpSolver()
    s.parameters.max_time_in_seconds = max(time_s, 0.2)
    s.parameters.num_workers = 1
    s.parameters.interleave_search = True
    s.parameters.linearization_level = 2
    s.parameters.random_seed = 0
    if s.solve(sub) not in (cp.OPTIMAL, cp.FEASIBLE):
        return None
    return prog.seq_from(lambda v: s.boolean_value(v))


def complete_hint(prog: _Program, fixed: dict[Any, int], time_s: float) -> dict[Any, int] | None:
    """A full assignment extending ``fixed`` (a short CP-SAT solve), or None."""
    cp = prog.cp
    sub = prog.m.clone()
    for v, k in fixed.items():
        sub.add(sub.get_bool_var_from_proto_index(v.index) == k)
    s = cp.CpSolver()
    s.parameters.max_time_in_seconds = max(time_s, 0.5)
    s.parameters.num_workers = 1
    st = s.solve(sub)
    if st not in (cp.OPTIMAL, cp.FEASIBLE):
        return None
    n = len(prog.m.proto.variables)
    return {i: int(s.value(sub.get_int_var_from_proto_index(i))) for i in range(n)}
