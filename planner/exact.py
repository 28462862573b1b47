"""``exact``: one frame of the core MDP solved as a time-expanded integer program, with a proof.

Why CP-SAT (OR-Tools) and not HiGHS: the program is a pure 0-1 program with many small logical
constraints (at most one UAV per cell, the index-order entry rule, the launch cell of a joining
UAV, the early end of the frame) that CP-SAT propagates as clauses and at-most-ones; it reports
a proven bound at any time, runs a portfolio (LNS, core-based bounds, LP with cuts) on one core
with ``interleave_search``, and OR-Tools is already a dependency, so nothing is added. How far
it gets in 60 s on one core is measured by ``swarmplan bench exact``.

**The program** (:func:`solve_cpsat`). From the state of env ``b`` at slot s0 the frame has
H = M - s0 slots, and the times tau = 0..H are the slot boundaries. Joins and leaves of
``scenario.swarm.schedule`` are fixed in advance: which UAV leaves (the highest active index) and
which slot a joining UAV takes (the lowest never used) do not depend on the plan, so the set
A_tau of UAVs flying slot tau is known (:func:`frame_schedule`). Variables, for each UAV u and
each tau it flies: ``x[u, tau, c]`` (u is in cell c at boundary tau) and ``y[u, tau, c, a]`` (u
takes action a from cell c in slot tau), only for the cells u can reach by then (breadth-first
over the cells that eqs. 6-7 allow, within the moves T_max leaves). Constraints, as
:func:`sim._kernels.move_uav_kernel` applies the rules:

* flow: one position per boundary, one action per slot, ``x`` follows ``y``; a move goes to a
  grid neighbour where ``cell_rate_ok & altitude_ok`` holds (hovering is always allowed);
* collisions: the UAVs move in index order and a move into a cell occupied *at that moment* is
  blocked, so (blocked moves are never optimal: a blocked move costs ``w_valid + w_penalty`` more
  than a hover and changes nothing else) at most one UAV ends a slot in each cell, and u may
  enter c in slot tau only if no UAV of higher index is in c at the start of slot tau (lower
  ones have moved already: following a lower-index UAV into the cell it just left is legal;
  swaps and rotations are blocked);
* T_max (eq. 11): a move is legal when time used + ``move_s[c, a]`` <= T_max, counting the
  time already used at s0 and ``hover_s`` per hover;
* a joining UAV appears at its launch cell, or the first free start cell when that one is
  held (:meth:`SwarmBatch._join_one`), encoded as a chain of occupancy literals; a leaving UAV
  still moves in the slot before it leaves;
* battery: the core's low-battery leave (battery < ``low_battery_fraction`` after a slot) is
  checked in advance: when even the most expensive move in every slot keeps each UAV above the
  threshold it never happens (the paper: 24 moves use 65 kJ of 360 kJ). Otherwise the program
  *constrains* each UAV to stay above it, which may exclude a better plan, so
  ``optimal_proven`` is false then;
* the early end of the frame (mission complete, no UAV can move within T_max, no UAV left): the
  core then stops and pays the hovers of the slots left for the UAVs active *at that moment*.
  The fixed-horizon program gives the same J unless a join or leave is scheduled after the
  earliest slot the frame could end, so only then the program adds end literals ``d[tau]``
  (after which every UAV hovers), the cumulative time/coverage/service literals they read, and
  the correction of the hover bonus to the UAV count at the end.

**The objective** is J of docs/objective.md for a legal plan, term by term: ``w_valid`` per
flying UAV and slot (a constant), minus ``w_energy * e / e_ref`` for every action (the core's
per-(cell, action) energy table: eq. 12-13 for a move into its target cell, ``P_oper hover_s``
for a hover), ``w_coverage`` per first visit of a non-strategic cell not yet covered (a start
cell is covered only once a UAV enters it), ``w_strategic (H(D) - H(u)) - w_unmet u`` read from
a one-hot table over the unmet count u (service per cell capped by the remaining demand phi),
with D the demand unmet at s0, and the early-end correction above.

**Integer scaling.** CP-SAT needs integer coefficients: every coefficient is multiplied by
``objective_scale`` (default 1e7 per unit of J) and rounded. Any solution has at most one
non-zero action term per UAV and slot, one one-hot term and one coverage term per cell, so its
scaled objective is within ``err`` (the sum over those groups of the largest rounding error in
each, about 1e-5 J at 10x10) of its true J. ``bound_j`` = constant + solver bound / scale +
``err`` is therefore a valid upper bound on the J of every plan, and an ``OPTIMAL`` status
proves the returned plan optimal to within ``2 err`` (``rounding_j`` in the report). Times are
integers of 1 us: a plan whose flight time lies within a few microseconds of T_max could be
judged on the wrong side (the replay check below would show it).

Every solution is checked by replaying it through :class:`SwarmBatch`: ``objective_j`` is that
replayed J, and when it differs from the program's value by more than 1e-6 the result is not
reported as proven (it happens only for a non-optimal solution that keeps moving after the
mission is complete, which the core never flies; never for a solved test case). Random joins and leaves (``join_prob`` or
``leave_prob`` > 0) cannot be planned exactly: the program plans the scheduled part and says
``optimal_proven: false`` with ``bound_j: null``.

**Proven** (``optimal_proven: true``) means the plan's replayed J is within
:data:`PROOF_REL_GAP` (1e-6, relative) of a valid upper bound: the convention of MIP solvers,
whose "optimal" is "within the relative gap tolerance" (1e-4 by default in HiGHS and CPLEX).

**A second bound, the walk relaxation** (:class:`_WalkRelaxation`, used when the frame cannot
end early before an event): each UAV's moves as edge multiplicities of a connected walk from its
start (Euler), without the slot-by-slot schedule and the collision rule. Its optimum bounds J
from above and is much smaller than the time-expanded program (no time symmetry); on the paper's
scenario its bound is far tighter than the program's LP bound. ``bound_j`` is the smaller of the
two bounds, and the relaxation's bound is added to the program as a valid cut (so its
searches stop once a plan reaches it). The relaxed walks are also turned into plans: flown one
move per slot (waiting where a cell is held), realised with exactly the relaxation's move
counts by a short feasibility solve, or, when that is impossible (a UAV parks where another
must pass), searched for in the neighbourhood of the walks (each UAV on its walk's cells and
their neighbours; the largest share of the time). A plan that meets the relaxation's bound is
optimal, with no further search.

**Warm start**: the best (by replayed J) of the greedy, lawnmower, pomo (the learned planner
with a wide sampling search, :data:`POMO_HINT_SAMPLES`) and walk plans is completed
into a full assignment (a CP-SAT solve with its moves fixed) and given as the hint of the full
search, which gets the time left.

**Bounds**: ``max_size`` caps cells x slots x UAVs (default 30 000: 10x10, U = 10, M = 24 is
24 000) and ``max_memory_mb`` the memory estimated from the number of arcs; both are checked
before anything is built and raise :class:`ExactTooLargeError`. CP-SAT's ``max_memory_in_mb``
is set too. One search worker by default.

``solve_dp`` (dynamic programming over joint states) is kept as the reference the tests
compare the program with on small cases.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.base import FramePlanner, Plan, Planner, SwarmState, register_planner
from sim.core import SwarmBatch
from sim.errors import SwarmplanError

__all__ = [
    "ExactPlanner",
    "ExactResult",
    "ExactTooLargeError",
    "FrameSchedule",
    "clone_envs",
    "frame_schedule",
    "replay",
    "solve_cpsat",
    "solve_dp",
]

log = logging.getLogger(__name__)

DEFAULT_MAX_SIZE = 30_000  # cells x slots x UAVs
DEFAULT_MAX_MEMORY_MB = 4096
_BYTES_PER_ARC = 6_000  # measured: 10x10, U=10 (74 760 arcs) peaks at 506 MB RSS
_TIME_UNITS_PER_S = 1_000_000


class ExactTooLargeError(SwarmplanError, ValueError):
    """The exact program of this frame is over the size or memory cap (raised before building)."""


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


#: ``optimal_proven`` means bound - J <= PROOF_REL_GAP |J|: MIP solvers' definition of an optimal
#: solution (HiGHS' and CPLEX's default relative gap is 1e-4; this is 100 x stricter)
PROOF_REL_GAP = 1e-6

#: pomo's sampled rollouts per symmetry for the warm start, by problem size (cells x UAV
#: slots): a wide search where it is cheap (about 2 s on the paper's 5 x 5 with 7 UAVs)
POMO_HINT_SAMPLES = ((200, 256), (800, 64))


def _pomo_plan(core: SwarmBatch, b: int) -> list[NDArray[np.int64]] | None:
    """The learned planner's best sampled plan from env ``b``'s state, as a warm start (a
    primal only: optimality is never taken from it, only from a bound that it meets). ``None``
    when the shipped policy cannot be loaded."""
    from planner.learned import PolicyError

    size = core.n_cells * core.U
    samples = next((s for cap, s in POMO_HINT_SAMPLES if size <= cap), None)
    try:
        from planner.pomo import PomoPlanner

        planner = PomoPlanner(core.model.scenario, samples=samples)
    except (PolicyError, SwarmplanError, OSError) as err:
        log.info("exact: no pomo warm start (%s)", err)
        return None
    return _rollout(core, b, planner)


# ---------------------------------------------------------------------------- the frame
@dataclass
class FrameSchedule:
    """What the plan cannot change about env ``b``'s frame from slot ``s0`` on.

    Boundaries tau = 0..H (slot s0 + tau starts at boundary tau). ``flying[tau]``: UAVs flying
    slot tau (0..H-1), in index order. ``t_in[u]``/``t_out[u]``: first and last boundary with a
    position for u (a leaver's last position is where it ends its last slot). ``start[u]``: cell
    at ``t_in`` (-1: a joiner, launched by the occupancy rule). ``joins[tau]``: joiners of
    boundary tau in the order they join. ``ends_empty``: the swarm is empty at boundary H (the
    frame stops there: no unmet penalty).
    """

    s0: int
    H: int
    H_full: int
    flying: list[list[int]]
    t_in: dict[int, int]
    t_out: dict[int, int]
    start: dict[int, int]
    joins: dict[int, list[int]]
    event_taus: list[int]
    ends_empty: bool
    random_events: bool
    uavs: list[int] = field(default_factory=list)


def frame_schedule(core: SwarmBatch, b: int = 0) -> FrameSchedule:
    """Replay the scheduled joins and leaves of env ``b``'s frame on sets (no plan needed)."""
    sc = core.model.scenario
    s0 = int(core.slot[b])
    M = core.M
    active = [int(u) for u in np.flatnonzero(core.active[b])]
    ever = {int(u) for u in np.flatnonzero(core.ever_active[b])}
    t_in = {u: 0 for u in active}
    start = {u: int(core.pos[b, u]) for u in active}
    t_out: dict[int, int] = {}
    joins: dict[int, list[int]] = {}
    flying: list[list[int]] = []
    sched: dict[int, tuple[int, int]] = {}
    for ev in sc.swarm.schedule:
        j, lv = sched.get(ev.slot, (0, 0))
        sched[ev.slot] = (j + ev.join, lv + ev.leave)
    H = M - s0
    event_taus = []
    ends_empty = False
    cur = sorted(active)
    for tau in range(H):
        flying.append(list(cur))
        s = s0 + tau + 1
        nj, nl = sched.get(s, (0, 0)) if s < M else (0, 0)
        if nj or nl:
            event_taus.append(tau + 1)
        for _ in range(nl):
            if cur:
                u = cur.pop()
                t_out[u] = tau + 1
        for _ in range(nj):
            free = [u for u in range(core.U) if u not in cur and u not in ever]
            if free:
                u = free[0]
                cur.append(u)
                cur.sort()
                ever.add(u)
                t_in[u] = tau + 1
                start[u] = -1
                joins.setdefault(tau + 1, []).append(u)
        if not cur and tau + 1 < H:
            H = tau + 1  # the core ends the frame: nobody left
            ends_empty = True
            break
    for u in t_in:
        t_out.setdefault(u, H)
    if not cur:
        ends_empty = True
    random_events = sc.swarm.join_prob > 0 or sc.swarm.leave_prob > 0
    return FrameSchedule(
        s0=s0,
        H=H,
        H_full=M - s0,
        flying=flying[:H],
        t_in=t_in,
        t_out=t_out,
        start=start,
        joins=joins,
        event_taus=[t for t in event_taus if t <= H],
        ends_empty=ends_empty,
        random_events=random_events,
        uavs=sorted(t_in),
    )


def _bfs(model, ok: NDArray[np.bool_], sources: list[int]) -> NDArray[np.int64]:
    """Moves from the nearest source to every cell, entering only ``ok`` cells (-1: never)."""
    dist = np.full(model.n_cells, -1, dtype=np.int64)
    q: deque[int] = deque()
    for s in sources:
        dist[s] = 0
        q.append(s)
    while q:
        p = q.popleft()
        for a in range(1, 5):
            t = int(model.move_target[p, a])
            if t >= 0 and ok[t] and dist[t] < 0:
                dist[t] = dist[p] + 1
                q.append(t)
    return dist


def _harmonic(n: int) -> float:
    return float(sum(1.0 / k for k in range(1, n + 1)))


def _launch_cands(core: SwarmBatch, u: int) -> list[int]:
    s = [int(c) for c in core._starts]
    return [s[u]] + [c for c in s if c != s[u]]


def estimate_size(core: SwarmBatch, b: int = 0, *, with_arcs: bool = True) -> dict[str, int]:
    """Cells x slots x UAVs of env ``b``'s program and its number of arcs (cheap: no model)."""
    fs = frame_schedule(core, b)
    size = int(core.n_cells * fs.H * len(fs.uavs))
    if not with_arcs:
        return {"cells": int(core.n_cells), "slots": int(fs.H), "uavs": len(fs.uavs), "size": size}
    cell_ok = core._cell_ok
    arcs = 0
    for u in fs.uavs:
        src = [fs.start[u]] if fs.start[u] >= 0 else _launch_cands(core, u)
        dist = _bfs(core.model, cell_ok, src)
        reach = np.sort(dist[dist >= 0])
        for tau in range(fs.t_in[u], fs.t_out[u]):
            arcs += 5 * int(np.searchsorted(reach, tau - fs.t_in[u], side="right"))
    return {
        "cells": int(core.n_cells),
        "slots": int(fs.H),
        "uavs": len(fs.uavs),
        "size": int(core.n_cells * fs.H * len(fs.uavs)),
        "arcs": arcs,
    }


def check_size(
    core: SwarmBatch,
    b: int = 0,
    *,
    max_size: int = DEFAULT_MAX_SIZE,
    max_memory_mb: float = DEFAULT_MAX_MEMORY_MB,
) -> dict[str, int]:
    """Raise :class:`ExactTooLargeError` when env ``b``'s program is over a cap."""
    est = estimate_size(core, b, with_arcs=False)
    if est["size"] > max_size:
        raise ExactTooLargeError(
            f"exact: cells x slots x UAVs = {est['cells']} x {est['slots']} x {est['uavs']} = "
            f"{est['size']} is over the cap max_size={max_size}; use a smaller grid, fewer "
            "slots or UAVs, or raise max_size (get_planner('exact', sc, max_size=N))"
        )
    est = estimate_size(core, b)
    mem_mb = est["arcs"] * _BYTES_PER_ARC / 2**20
    if mem_mb > max_memory_mb:
        raise ExactTooLargeError(
            f"exact: the program of {est['arcs']} arcs needs about {mem_mb:.0f} MB, over the cap "
            f"max_memory_mb={max_memory_mb:g}; use a smaller case or raise max_memory_mb"
        )
    return est


# ---------------------------------------------------------------------------- the program
@dataclass
class ExactResult:
    """One env's solution: joint actions per slot, the replayed J, the proven bound."""

    seq: list[NDArray[np.int64]]
    objective_j: float  # J of replaying seq through SwarmBatch
    bound_j: float | None  # upper bound on J of every plan (None: random events)
    optimal_proven: bool
    status: str
    solve_s: float
    model_j: float  # J of seq by the program's own arithmetic
    rounding_j: float  # 2 * the objective's worst-case rounding error
    hint_j: float | None = None
    hint_from: str = ""
    notes: list[str] = field(default_factory=list)

    @property
    def gap(self) -> float | None:
        if self.bound_j is None:
            return None
        return max(self.bound_j - self.objective_j, 0.0) / max(abs(self.objective_j), 1e-9)

    def report(self) -> dict[str, Any]:
        return {
            "method": "cpsat",
            "optimal_proven": self.optimal_proven,
            "objective_j": self.objective_j,
            "bound_j": self.bound_j,
            "gap": self.gap,
            "solve_s": round(self.solve_s, 3),
            "status": self.status,
            "rounding_j": self.rounding_j,
            "hint_j": self.hint_j,
            "hint_from": self.hint_from,
            "notes": list(self.notes),
        }


class _Program:
    """The CP-SAT model of env ``b``'s frame (see the module docstring)."""

    def __init__(self, core: SwarmBatch, b: int, scale: float) -> None:
        from ortools.sat.python import cp_model

        self.cp = cp_model
        self.core = core
        self.b = b
        self.scale = scale
        m = core.model
        self.model = m
        self.fs = fs = frame_schedule(core, b)
        sc = m.scenario
        w = core.w
        H = fs.H
        self.m = md = cp_model.CpModel()
        self.notes: list[str] = []
        cell_ok = core._cell_ok
        C = core.n_cells
        tgt = m.move_target
        K = _TIME_UNITS_PER_S
        move_t = np.rint(core._move_s * K).astype(np.int64)  # (C, 5) incl. hover in col 0
        hover_t = int(round(core._hover_s * K))
        min_move_s = core._min_move_s()
        e_ref = m.energy_ref_j
        # ------------------------------------------------------------------ reach sets
        self.x: dict[tuple[int, int, int], Any] = {}
        self.y: dict[tuple[int, int, int, int], Any] = {}
        reach: dict[tuple[int, int], list[int]] = {}
        t_cap: dict[int, int] = {}
        for u in fs.uavs:
            used = 0.0 if fs.start[u] < 0 else float(core.time_used_s[b, u])
            t_cap[u] = int(math.floor((core.t_max_s - used) * K + 1e-3))
            min_t = int(move_t[cell_ok][:, 1:].min()) if cell_ok.any() else 1
            kmax = max(t_cap[u], 0) // max(min_t, 1)
            src = [fs.start[u]] if fs.start[u] >= 0 else _launch_cands(core, u)
            dist = _bfs(m, cell_ok, src)
            for tau in range(fs.t_in[u], fs.t_out[u] + 1):
                lim = min(tau - fs.t_in[u], kmax)
                cells = [int(c) for c in np.flatnonzero((dist >= 0) & (dist <= lim))]
                if tau == fs.t_in[u] and fs.start[u] < 0:
                    n_before = len(
                        [v for v in fs.flying[tau] if v != u] if tau < H else []
                    )  # at most this many launch cells are taken
                    cells = _launch_cands(core, u)[: n_before + 1]
                reach[(u, tau)] = cells
                for c in cells:
                    self.x[(u, tau, c)] = md.NewBoolVar(f"x{u}_{tau}_{c}")
                md.AddExactlyOne([self.x[(u, tau, c)] for c in cells])
        self.reach = reach
        # arcs and flow
        obj: list[tuple[Any, float]] = []  # (literal or expr, coefficient in J)
        groups: list[list[float]] = []  # coefficient groups, at most one term of each is 1
        enter: dict[tuple[int, int, int], list[Any]] = {}  # (u, tau, c) -> arcs into c
        hover_lit: dict[tuple[int, int], list[Any]] = {}
        # (u, tau) -> [(var, action, time units, energy J)]
        self.y_by: dict[tuple[int, int], list[tuple[Any, int, int, float]]] = {}
        for u in fs.uavs:
            for tau in range(fs.t_in[u], fs.t_out[u]):
                nxt = set(reach[(u, tau + 1)])
                into: dict[int, list[Any]] = {}
                grp = []
                for p in reach[(u, tau)]:
                    outs = []
                    for a in range(5):
                        t = p if a == 0 else int(tgt[p, a])
                        if a and (t < 0 or not cell_ok[t] or t not in nxt):
                            continue
                        if a == 0 and t not in nxt:
                            continue
                        if a and move_t[t, a] > t_cap[u]:
                            continue
                        v = md.NewBoolVar(f"y{u}_{tau}_{p}_{a}")
                        self.y[(u, tau, p, a)] = v
                        outs.append(v)
                        into.setdefault(t, []).append(v)
                        e = core._move_e[t, a] if a else core._hover_e
                        dt = int(move_t[t, a]) if a else hover_t
                        self.y_by.setdefault((u, tau), []).append((v, a, dt, float(e)))
                        coef = -w.energy * e / e_ref
                        if coef != 0.0:
                            obj.append((v, coef))
                            grp.append(coef)
                        if a:
                            enter.setdefault((u, tau, t), []).append(v)
                        else:
                            hover_lit.setdefault((u, tau), []).append(v)
                    md.Add(sum(outs) == self.x[(u, tau, p)])
                for c in reach[(u, tau + 1)]:
                    md.Add(sum(into.get(c, [])) == self.x[(u, tau + 1, c)])
                groups.append(grp)
        self.enter = enter
        # ------------------------------------------------------------------ collisions
        for tau in range(1, H + 1):
            movers = fs.flying[tau - 1]
            for c in range(C):
                lits = [self.x[(v, tau, c)] for v in movers if (v, tau, c) in self.x]
                if len(lits) > 1:
                    md.AddAtMostOne(lits)
        for tau in range(H):
            fl = fs.flying[tau]
            for i, u in enumerate(fl):
                higher = fl[i + 1 :]
                if not higher:
                    continue
                for c in range(C):
                    arcs = enter.get((u, tau, c))
                    if not arcs:
                        continue
                    hs = [self.x[(v, tau, c)] for v in higher if (v, tau, c) in self.x]
                    if hs:
                        md.AddAtMostOne(arcs + hs)
        # joiners: the launch cell is the first free start cell
        for tau, js in fs.joins.items():
            stay = [v for v in fs.flying[tau] if fs.t_in[v] < tau] if tau < H else []
            placed: list[int] = []
            for j in js:
                cands = reach[(j, tau)]
                occ = []
                for c in cands:
                    lits = [self.x[(v, tau, c)] for v in stay if (v, tau, c) in self.x]
                    lits += [self.x[(v, tau, c)] for v in placed if (v, tau, c) in self.x]
                    occ.append(lits)
                for i, c in enumerate(cands):
                    lc = self.x[(j, tau, c)]
                    for lit in occ[i]:
                        md.AddImplication(lc, lit.Not())
                    for i2 in range(i):
                        if occ[i2]:
                            md.AddBoolOr(occ[i2]).OnlyEnforceIf(lc)
                        else:
                            md.Add(lc == 0)
                placed.append(j)
        # ------------------------------------------------------------------ time and battery
        self.T: dict[tuple[int, int], Any] = {}
        hover_s_pos = hover_t > 0
        for u in fs.uavs:
            if not hover_s_pos:
                terms = [
                    dt * v
                    for tau in range(fs.t_in[u], fs.t_out[u])
                    for v, _a, dt, _e in self.y_by.get((u, tau), [])
                    if dt
                ]
                md.Add(sum(terms) <= max(t_cap[u], 0))
        # early end: is it possible before a scheduled event, or with moves cheaper than hovers?
        n_uncov = int((~core.covered[b]).sum())
        union_reach = set()
        for (_u, _tau), cells in reach.items():
            union_reach.update(cells)
        uncov = np.flatnonzero(~core.covered[b])
        complete_possible = all(cell_ok[c] and c in union_reach for c in uncov)
        umax = max((len(f) for f in fs.flying), default=1)
        tau_complete = max(1, math.ceil(n_uncov / max(umax, 1))) if complete_possible else H + 1
        max_step_s = max(float(core._move_s[:, 1:].max()), core._hover_s)
        tau_noact = H + 1
        for tau in range(1, H):
            fl = [v for v in fs.flying[tau]] if tau < H else []
            if fl and all(
                (0.0 if fs.start[v] < 0 else float(core.time_used_s[b, v]))
                + (tau - fs.t_in[v]) * max_step_s
                + min_move_s
                > core.t_max_s
                for v in fl
            ):
                tau_noact = tau
                break
        self.tau_end = tau_end = min(tau_complete, tau_noact)
        hover_dominates = core._hover_e <= float(core._move_e[:, 1:].min())
        need_end = any(t > tau_end for t in fs.event_taus) or (
            tau_complete < H and not hover_dominates
        )
        if hover_s_pos or need_end:
            for u in fs.uavs:
                t0 = 0 if fs.start[u] < 0 else int(round(core.time_used_s[b, u] * K))
                prev = md.NewConstant(t0)
                self.T[(u, fs.t_in[u])] = prev
                hi = t0 + (fs.t_out[u] - fs.t_in[u]) * int(max(move_t.max(), hover_t))
                cap_abs = t0 + t_cap[u]
                for tau in range(fs.t_in[u], fs.t_out[u]):
                    nxt_T = md.NewIntVar(0, hi, f"T{u}_{tau + 1}")
                    dts = [dt * v for v, _a, dt, _e in self.y_by.get((u, tau), []) if dt]
                    md.Add(nxt_T == prev + sum(dts))
                    if hover_s_pos:
                        h = md.NewBoolVar(f"h{u}_{tau}")
                        md.Add(sum(hover_lit.get((u, tau), [])) == h)
                        md.Add(nxt_T <= cap_abs).OnlyEnforceIf(h.Not())
                    self.T[(u, tau + 1)] = nxt_T
                    prev = nxt_T
        low = sc.uav.low_battery_fraction * sc.uav.battery_j
        e_max = max(float(core._move_e.max()), core._hover_e)
        self.battery_safe = True
        for u in fs.uavs:
            bat = sc.uav.battery_j if fs.start[u] < 0 else float(core.battery_j[b, u])
            n_sl = fs.t_out[u] - fs.t_in[u]
            if bat - n_sl * e_max >= low:
                continue
            self.battery_safe = False
            terms = [
                int(math.ceil(e * 1000)) * v
                for tau in range(fs.t_in[u], fs.t_out[u])
                for v, _a, _dt, e in self.y_by.get((u, tau), [])
            ]
            md.Add(sum(terms) <= int(math.floor((bat - low) * 1000)))
        if not self.battery_safe:
            self.notes.append(
                "the battery could fall below the low-battery share: the program keeps every UAV "
                "above it, which may exclude a better plan (not proven)"
            )
        # ------------------------------------------------------------------ coverage, service
        strategic = core.strategic[b]
        rem = core.remaining[b]
        all_enter: dict[int, list[Any]] = {}
        for (_u, _tau, c), arcs in enter.items():
            all_enter.setdefault(c, []).extend(arcs)
        for c in range(C):
            if strategic[c] or core.covered[b, c] or c not in all_enter or w.coverage == 0:
                continue
            cv = md.NewBoolVar(f"cov{c}")
            md.Add(cv <= sum(all_enter[c]))
            obj.append((cv, w.coverage))
            groups.append([w.coverage])
        R0 = int(rem.sum())
        served = []
        for c in np.flatnonzero(rem > 0):
            c = int(c)
            s = md.NewIntVar(0, int(rem[c]), f"srv{c}")
            md.Add(s <= sum(all_enter.get(c, [])))
            served.append(s)
        z = [md.NewBoolVar(f"unmet{k}") for k in range(R0 + 1)]
        md.AddExactlyOne(z)
        md.Add(sum(k * z[k] for k in range(R0 + 1)) == R0 - sum(served))
        self.z = z
        H_R0 = _harmonic(R0)
        pen_const = not fs.ends_empty
        zc = []
        for k in range(R0 + 1):
            coef = w.strategic * (H_R0 - _harmonic(k)) - (w.unmet_demand * k if pen_const else 0)
            if coef != 0.0:
                obj.append((z[k], coef))
            zc.append(coef)
        groups.append(zc)
        # constant: w_valid per flying UAV and slot
        const = w.valid * sum(len(f) for f in fs.flying)
        # ------------------------------------------------------------------ early end
        self.d: dict[int, Any] = {}
        if need_end:
            self.notes.append(f"early end modelled from boundary {tau_end}")
            self._add_end(tau_end, complete_possible, tau_complete, tau_noact, obj, groups, z)
        self.const = const
        self.obj = obj
        self.err = (
            sum(max((abs(round(c * scale) - c * scale) for c in g), default=0.0) for g in groups)
            / scale
        )
        self.obj_expr = sum(int(round(c * scale)) * v for v, c in obj)
        md.Maximize(self.obj_expr)

    def cap_objective(self, bound_j: float) -> None:
        """Add the valid cut "scaled objective <= that of J = ``bound_j``" (a proven bound)."""
        self.m.Add(self.obj_expr <= int(math.floor((bound_j - self.const + self.err) * self.scale)))

    def _add_end(self, tau_end, complete_possible, tau_complete, tau_noact, obj, groups, z):
        """End literals d[tau] (the frame has ended at or before boundary tau)."""
        md, fs, core, b = self.m, self.fs, self.core, self.b
        H = fs.H
        w = core.w
        K = _TIME_UNITS_PER_S
        thr = int(round((core.t_max_s - core._min_move_s()) * K))
        C = core.n_cells
        rem = core.remaining[b]
        cum_enter: dict[int, list[Any]] = {c: [] for c in range(C)}
        prev_d = None
        cv_prev: dict[int, Any] = {}
        for tau in range(1, H):
            for (_u, tt, c), arcs in self.enter.items():
                if tt == tau - 1:
                    cum_enter[c].extend(arcs)
            if tau < tau_end:
                continue
            conds = []
            if tau >= tau_noact:
                gs = []
                for v in fs.flying[tau]:
                    g = md.NewBoolVar(f"g{v}_{tau}")
                    Tv = self.T[(v, tau)]
                    md.Add(Tv > thr).OnlyEnforceIf(g)
                    md.Add(Tv <= thr).OnlyEnforceIf(g.Not())
                    gs.append(g)
                na = md.NewBoolVar(f"noact{tau}")
                md.AddBoolAnd(gs).OnlyEnforceIf(na)
                md.AddBoolOr([g.Not() for g in gs]).OnlyEnforceIf(na.Not())
                conds.append(na)
            if complete_possible and tau >= tau_complete:
                parts = []
                for c in range(C):
                    if core.covered[b, c] and rem[c] == 0:
                        continue
                    need = max(int(rem[c]), 0 if core.covered[b, c] else 1)
                    lit = md.NewBoolVar(f"cv{c}_{tau}")
                    s = sum(cum_enter[c])
                    md.Add(s >= need).OnlyEnforceIf(lit)
                    md.Add(s <= need - 1).OnlyEnforceIf(lit.Not())
                    parts.append(lit)
                    cv_prev[c] = lit
                cp = md.NewBoolVar(f"complete{tau}")
                md.AddBoolAnd(parts).OnlyEnforceIf(cp)
                md.AddBoolOr([p.Not() for p in parts]).OnlyEnforceIf(cp.Not())
                conds.append(cp)
            d = md.NewBoolVar(f"d{tau}")
            lits = conds + ([prev_d] if prev_d is not None else [])
            md.AddBoolOr(lits).OnlyEnforceIf(d)
            for lit in lits:
                md.AddImplication(lit, d)
            # after the end every UAV hovers
            for v in fs.flying[tau]:
                moves = [y for y, a, _dt, _e in self.y_by.get((v, tau), []) if a]
                if moves:
                    md.Add(sum(moves) == 0).OnlyEnforceIf(d)
            self.d[tau] = d
            prev_d = d
        if not self.d:
            return
        # correction: the core pays |A_tau_end| hovers per slot left; the program |A_t| per slot
        hover_r = w.valid - w.energy * core._hover_e / core.model.energy_ref_j
        taus = sorted(self.d)
        for i, tau in enumerate(taus):
            core_pays = (fs.H_full - tau) * len(fs.flying[tau])
            corr = hover_r * (core_pays - sum(len(fs.flying[t]) for t in range(tau, H)))
            if corr == 0.0:
                continue
            # f_tau = d_tau - d_{tau-1}
            obj.append((self.d[tau], corr))
            if i > 0:
                obj.append((self.d[taus[i - 1]], -corr))
            groups.append([corr])
            groups.append([corr])
        if fs.ends_empty:
            # the unmet penalty applies only when the frame ended before the swarm emptied
            last = self.d[taus[-1]]
            R0 = len(z) - 1
            pk = []
            for k in range(1, R0 + 1):
                p = md.NewBoolVar(f"pen{k}")
                md.AddBoolAnd([z[k], last]).OnlyEnforceIf(p)
                md.AddBoolOr([z[k].Not(), last.Not()]).OnlyEnforceIf(p.Not())
                obj.append((p, -w.unmet_demand * k))
                pk.append(-w.unmet_demand * k)
            groups.append(pk)

    # ------------------------------------------------------------------ solutions
    def seq_from(self, val) -> list[NDArray[np.int64]]:
        seq = [np.zeros(self.core.U, dtype=np.int64) for _ in range(self.fs.H)]
        for (u, tau, _p, a), v in self.y.items():
            if a and val(v):
                seq[tau][u] = a
        return seq

    def j_of(self, val) -> float:
        return self.const + sum(c * val(v) for v, c in self.obj)

    def hint_from_seq(self, seq: list[NDArray[np.int64]]) -> dict[Any, int] | None:
        """Positions and arcs of a plan replayed in the core (blocked moves become hovers)."""
        c = clone_envs(self.core, np.array([self.b]))
        fixed: dict[Any, int] = {}
        tgt = self.model.move_target
        for tau in range(self.fs.H):
            pos0 = c.pos[0].copy()
            for u in self.fs.flying[tau]:
                if pos0[u] >= 0 and (u, tau, int(pos0[u])) in self.x:
                    fixed[self.x[(u, tau, int(pos0[u]))]] = 1
            if c.done[0]:
                break
            a = seq[tau] if tau < len(seq) else np.zeros(c.U, dtype=np.int64)
            for u in range(c.U):  # SwarmBatch.step, UAV by UAV, to see moves before leaves
                c.move_uav(u, np.asarray(a[u : u + 1]))
            pos1 = c.pos[0].copy()
            res = c.end_slot()
            del res
            for u in self.fs.flying[tau]:
                p, q = int(pos0[u]), int(pos1[u])
                act = 0 if q == p else next(k for k in range(1, 5) if tgt[p, k] == q)
                key = (u, tau, p, act)
                if key not in self.y:
                    return None
                fixed[self.y[key]] = 1
        return fixed

    def realise(
        self, counts: dict[tuple[int, int, int], int], time_s: float
    ) -> list[NDArray[np.int64]] | None:
        """A schedule whose moves are exactly ``counts`` ((u, cell, action) -> times), or None;
        ``self.unschedulable`` says whether None is a proof that no legal plan has them."""
        cp = self.cp
        self.unschedulable = False
        sub = self.m.clone()
        per: dict[tuple[int, int, int], list[Any]] = {}
        for (u, _tau, p, a), v in self.y.items():
            if a:
                per.setdefault((u, p, a), []).append(v)
        for key, k in counts.items():
            lits = per.get(key, [])
            if k and not lits:
                self.unschedulable = True
                return None
            if lits:
                sub.Add(sum(sub.GetBoolVarFromProtoIndex(v.index) for v in lits) == k)
        for key, lits in per.items():
            if key not in counts:
                sub.Add(sum(sub.GetBoolVarFromProtoIndex(v.index) for v in lits) == 0)
        sub.ClearObjective()
        s = cp.CpSolver()
        s.parameters.max_time_in_seconds = max(time_s, 0.2)
        s.parameters.num_workers = 1
        s.parameters.random_seed = 0
        st = s.Solve(sub)
        if st not in (cp.OPTIMAL, cp.FEASIBLE):
            self.unschedulable = st == cp.INFEASIBLE
            return None
        return self.seq_from(lambda v: s.BooleanValue(v))

    def search_near(
        self, counts: dict[tuple[int, int, int], int], time_s: float
    ) -> list[NDArray[np.int64]] | None:
        """The best plan found in ``time_s`` whose UAVs stay on the cells of their relaxed
        walks and the cells next to them (a neighbourhood of the relaxation), or None."""
        cp = self.cp
        tgt = self.model.move_target
        near: dict[int, set[int]] = {}
        for (u, i, a), k in counts.items():
            if k:
                near.setdefault(u, set()).update((i, int(tgt[i, a])))
        for cells in near.values():
            cells.update({int(t) for c in list(cells) for t in tgt[c, 1:] if t >= 0})
        sub = self.m.clone()
        for (u, _tau, c), v in self.x.items():
            if u in near and c not in near[u] and self.fs.start.get(u, -1) >= 0:
                sub.Add(sub.GetBoolVarFromProtoIndex(v.index) == 0)
        s = cp.CpSolver()
        s.parameters.max_time_in_seconds = max(time_s, 0.2)
        s.parameters.num_workers = 1
        s.parameters.interleave_search = True
        s.parameters.linearization_level = 2
        s.parameters.random_seed = 0
        if s.Solve(sub) not in (cp.OPTIMAL, cp.FEASIBLE):
            return None
        return self.seq_from(lambda v: s.BooleanValue(v))

    def complete_hint(self, fixed: dict[Any, int], time_s: float) -> dict[Any, int] | None:
        """A full assignment extending ``fixed`` (a short CP-SAT solve), or None."""
        cp = self.cp
        sub = self.m.clone()
        for v, k in fixed.items():
            sub.Add(sub.GetBoolVarFromProtoIndex(v.index) == k)
        s = cp.CpSolver()
        s.parameters.max_time_in_seconds = max(time_s, 0.5)
        s.parameters.num_workers = 1
        st = s.Solve(sub)
        if st not in (cp.OPTIMAL, cp.FEASIBLE):
            return None
        n = len(self.m.Proto().variables)
        return {i: int(s.Value(sub.GetIntVarFromProtoIndex(i))) for i in range(n)}


class _WalkRelaxation:
    """Each UAV's walk as edge multiplicities, without time or collisions: an upper bound.

    A walk from the start cell is an edge multiset with out - in = [start] - [end] at every cell
    that is connected to the start (a single-commodity flow); by Euler every such multiset is a
    walk. Dropping the slot-by-slot schedule and the collision rule leaves a relaxation of the
    frame (valid when the frame cannot end early before an event, i.e. without end literals):
    its optimum bounds J from above, and its walks scheduled one move per slot are a plan that
    often meets the bound, which then proves itself.
    """

    def __init__(self, prog: _Program, *, order_cuts: bool = True) -> None:
        from ortools.sat.python import cp_model

        self.cp = cp_model
        core, b, fs = prog.core, prog.b, prog.fs
        m = core.model
        w = core.w
        self.prog = prog
        self.md = md = cp_model.CpModel()
        cell_ok = core._cell_ok
        tgt = m.move_target
        K = _TIME_UNITS_PER_S
        e_ref = m.energy_ref_j
        obj: list[tuple[Any, float]] = []
        groups: list[list[float]] = []
        entries: dict[int, list[Any]] = {}
        self.n: dict[tuple[int, int, int], Any] = {}
        self.start: dict[tuple[int, int], Any] = {}
        hover_c = -w.energy * core._hover_e / e_ref
        const = prog.const
        scale = prog.scale
        mv_err = 0.0
        for u in fs.uavs:
            u_err = 0.0
            slots = fs.t_out[u] - fs.t_in[u]
            cells = set(prog.reach[(u, fs.t_out[u])])
            starts = prog.reach[(u, fs.t_in[u])]
            lmax = slots
            self.lmax = max(getattr(self, "lmax", 0), lmax)
            out: dict[int, list[Any]] = {c: [] for c in cells}
            inn: dict[int, list[Any]] = {c: [] for c in cells}
            time_terms = []
            moves = []
            for i in cells:
                for a in range(1, 5):
                    j = int(tgt[i, a])
                    if j < 0 or j not in cells or not cell_ok[j]:
                        continue
                    v = md.NewIntVar(0, lmax, f"n{u}_{i}_{a}")
                    self.n[(u, i, a)] = v
                    out[i].append(v)
                    inn[j].append(v)
                    entries.setdefault(j, []).append(v)
                    moves.append(v)
                    time_terms.append(int(round(core._move_s[j, a] * K)) * v)
                    coef = -w.energy * core._move_e[j, a] / e_ref - hover_c
                    if coef != 0.0:
                        obj.append((v, coef))
                        u_err = max(u_err, abs(round(coef * scale) - coef * scale))
            mv_err += lmax * u_err  # at most lmax move units, each off by at most u_err
            md.Add(sum(moves) <= lmax)
            used = 0.0 if fs.start[u] < 0 else float(core.time_used_s[b, u])
            cap = int(math.floor((core.t_max_s - used) * K + 1e-3))
            md.Add(sum(time_terms) <= max(cap, 0))
            const += hover_c * slots  # every slot without a move is a hover
            st = {c: md.NewBoolVar(f"s{u}_{c}") for c in starts}
            md.AddExactlyOne(st.values())
            en = {c: md.NewBoolVar(f"e{u}_{c}") for c in cells}
            md.AddExactlyOne(en.values())
            for c in cells:
                md.Add(sum(out[c]) - sum(inn[c]) == st.get(c, 0) - en[c])
                self.start[(u, c)] = st.get(c)
            # connectivity: one unit of flow from the start to every entered cell
            vis = {c: md.NewBoolVar(f"v{u}_{c}") for c in cells}
            flow_in: dict[int, list[Any]] = {c: [] for c in cells}
            flow_out: dict[int, list[Any]] = {c: [] for c in cells}
            for (uu, i, a), v in self.n.items():
                if uu != u:
                    continue
                j = int(tgt[i, a])
                f = md.NewIntVar(0, len(cells), f"f{u}_{i}_{a}")
                md.Add(f <= len(cells) * v)
                flow_out[i].append(f)
                flow_in[j].append(f)
            for c in cells:
                md.Add(sum(inn[c]) <= lmax * vis[c])
                src = md.NewIntVar(0, len(cells), f"src{u}_{c}")
                if c in st:
                    md.Add(src <= len(cells) * st[c])
                else:
                    md.Add(src == 0)
                md.Add(src + sum(flow_in[c]) - sum(flow_out[c]) == vis[c])
        self.entries = entries
        if order_cuts:
            self._add_order_cuts()
        strategic = core.strategic[b]
        rem = core.remaining[b]
        for c in range(core.n_cells):
            if strategic[c] or core.covered[b, c] or c not in entries or w.coverage == 0:
                continue
            cv = md.NewBoolVar(f"cov{c}")
            md.Add(cv <= sum(entries[c]))
            obj.append((cv, w.coverage))
            groups.append([w.coverage])
        R0 = int(rem.sum())
        served = []
        for c in np.flatnonzero(rem > 0):
            sv = md.NewIntVar(0, int(rem[c]), f"srv{c}")
            md.Add(sv <= sum(entries.get(int(c), [])))
            served.append(sv)
        z = [md.NewBoolVar(f"unmet{k}") for k in range(R0 + 1)]
        md.AddExactlyOne(z)
        md.Add(sum(k * z[k] for k in range(R0 + 1)) == R0 - sum(served))
        pen = not fs.ends_empty
        zc = []
        for k in range(R0 + 1):
            c = w.strategic * (_harmonic(R0) - _harmonic(k)) - (w.unmet_demand * k if pen else 0)
            obj.append((z[k], c))
            zc.append(c)
        groups.append(zc)
        self.err = (
            sum(max((abs(round(c * scale) - c * scale) for c in g), default=0.0) for g in groups)
            + mv_err
        ) / scale
        self.const = const
        self.obj = obj
        md.Maximize(sum(int(round(c * scale)) * v for v, c in obj))

    def _add_order_cuts(self) -> None:
        """Valid cuts from the start cells, which are held until their UAV leaves them.

        For the UAVs in the air from the first boundary at a known cell s_u: a UAV that never
        moves (and flies the whole frame) holds s_u all frame, so no other UAV enters s_u; and
        with F_u the slot of u's first move, a first move of u into s_v needs v gone first:
        F_u >= F_v + [u < v] (v moves earlier, or in the same slot before u in index order).
        Around a cycle of first moves (a swap, a rotation) these sum to a contradiction, as in
        the core, where such moves are blocked."""
        prog, md = self.prog, self.md
        fs, tgt = prog.fs, prog.model.move_target
        fixed = [u for u in fs.uavs if fs.start[u] >= 0 and fs.t_in[u] == 0]
        whole = {u for u in fixed if fs.t_out[u] == fs.H}
        holder = {fs.start[u]: u for u in fixed}
        moved: dict[int, Any] = {}
        first: dict[tuple[int, int], Any] = {}
        F: dict[int, Any] = {}
        for u in fixed:
            s = fs.start[u]
            outs = {a: self.n[(u, s, a)] for a in range(1, 5) if (u, s, a) in self.n}
            mv = md.NewBoolVar(f"moved{u}")
            moves = [v for (uu, _i, _a), v in self.n.items() if uu == u]
            md.Add(sum(moves) >= 1).OnlyEnforceIf(mv)
            md.Add(sum(moves) == 0).OnlyEnforceIf(mv.Not())
            moved[u] = mv
            F[u] = md.NewIntVar(0, max(fs.t_out[u] - 1, 0), f"F{u}")
            fl = []
            for a, v in outs.items():
                f = md.NewBoolVar(f"first{u}_{a}")
                md.Add(v >= 1).OnlyEnforceIf(f)
                first[(u, a)] = f
                fl.append(f)
            md.Add(sum(fl) == mv)
        for v in whole:
            sv = fs.start[v]
            for (u, i, a), n in self.n.items():
                if u != v and int(tgt[i, a]) == sv:
                    md.Add(n == 0).OnlyEnforceIf(moved[v].Not())
        for (u, a), f in first.items():
            v = holder.get(int(tgt[fs.start[u], a]))
            if v is None or v == u or v not in whole:
                continue
            md.AddImplication(f, moved[v])
            md.Add(F[u] >= F[v] + (1 if u < v else 0)).OnlyEnforceIf(f)
        self.moved, self.first, self.F = moved, first, F

    def add_distance(self, want: dict[int, int], *, lo: int = 0, hi: int | None = None) -> None:
        """Keep the walks whose entry profile is at L1 distance lo..hi from ``want`` (cell ->
        entries; the distance sums |entries of c - want[c]| over the cells)."""
        md = self.md
        devs = []
        for c in range(self.prog.core.n_cells):
            lits = self.entries.get(c, [])
            k = want.get(c, 0)
            if not lits:
                continue  # never entered: no deviation the walks can change
            if hi == 0:
                md.Add(sum(lits) == k)
                continue
            dv = md.NewIntVar(0, max(len(lits) * self.lmax, k), f"dev{c}")
            md.Add(dv >= sum(lits) - k)
            md.Add(dv >= k - sum(lits))
            if lo:  # dv is |entries - k| exactly where the lower bound needs it
                up = md.NewBoolVar(f"devup{c}")
                md.Add(dv <= sum(lits) - k).OnlyEnforceIf(up)
                md.Add(dv <= k - sum(lits)).OnlyEnforceIf(up.Not())
            devs.append(dv)
        if hi is not None and hi > 0:
            md.Add(sum(devs) <= hi)
        if lo:
            md.Add(sum(devs) >= lo)

    def exclude_counts(self, counts: dict[tuple[int, int, int], int]) -> None:
        """A no-good: the move counts ``counts`` (an unschedulable set of walks) are excluded."""
        md = self.md
        diff = []
        for k, v in self.n.items():
            b = md.NewBoolVar("")
            md.Add(v != counts.get(k, 0)).OnlyEnforceIf(b)
            md.Add(v == counts.get(k, 0)).OnlyEnforceIf(b.Not())
            diff.append(b)
        md.AddBoolOr(diff)

    def solve(self, time_s: float, workers: int) -> tuple[float | None, dict[int, list[int]]]:
        """The bound on J (None: not proven within ``time_s``) and each UAV's walk (cells)."""
        s = self.cp.CpSolver()
        s.parameters.max_time_in_seconds = max(time_s, 0.1)
        s.parameters.num_workers = workers
        s.parameters.interleave_search = workers == 1  # a portfolio on one core
        s.parameters.linearization_level = 2
        s.parameters.random_seed = 0
        st = s.Solve(self.md)
        walks: dict[int, list[int]] = {}
        self.proven = st == self.cp.OPTIMAL
        self.infeasible = st == self.cp.INFEASIBLE
        self.counts: dict[tuple[int, int, int], int] = {}
        self.value_j = float("nan")
        if st not in (self.cp.OPTIMAL, self.cp.FEASIBLE):
            return None, walks  # CP-SAT's bound is not meaningful without a solution
        bound = self.const + s.BestObjectiveBound() / self.prog.scale + self.err
        self.value_j = self.const + s.ObjectiveValue() / self.prog.scale
        self.counts = {k: int(s.Value(v)) for k, v in self.n.items()}
        tgt = self.prog.model.move_target
        for u in self.prog.fs.uavs:
            adj: dict[int, list[int]] = {}
            start = None
            for (uu, i, a), v in self.n.items():
                if uu == u:
                    adj.setdefault(i, []).extend([int(tgt[i, a])] * int(s.Value(v)))
            for (uu, c), lit in self.start.items():
                if uu == u and lit is not None and s.BooleanValue(lit):
                    start = c
            walks[u] = _euler_walk(adj, start) if start is not None else []
        return bound, walks


def _euler_walk(adj: dict[int, list[int]], start: int) -> list[int]:
    """Hierholzer: the cells of an Euler trail from ``start`` over the edge multiset ``adj``."""
    adj = {k: sorted(v, reverse=True) for k, v in adj.items()}
    stack, walk = [start], []
    while stack:
        v = stack[-1]
        if adj.get(v):
            stack.append(adj[v].pop())
        else:
            walk.append(stack.pop())
    return walk[::-1]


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
    scheduled exactly (:meth:`_Program.realise`); walks that cannot be scheduled are excluded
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
            rk.solve(min(left, step_s), workers)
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
            seq = prog.realise(rk.counts, min(10.0, left))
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


def solve_cpsat(
    core: SwarmBatch,
    b: int = 0,
    *,
    time_limit_s: float = 60.0,
    workers: int = 1,
    objective_scale: float = 1e7,
    max_size: int = DEFAULT_MAX_SIZE,
    max_memory_mb: float = DEFAULT_MAX_MEMORY_MB,
    hint_seqs: dict[str, list[NDArray[np.int64]]] | None = None,
    use_heuristic_hints: bool = True,
    use_walk_bound: bool = True,
    walk_time_share: float = 0.1,
    near_time_share: float = 0.6,
    use_ladder: bool = True,
    ladder_time_share: float = 0.6,
    ladder_step_share: float = 0.15,
) -> ExactResult:
    """Solve env ``b``'s frame exactly (see the module docstring); raises
    :class:`ExactTooLargeError` before building anything when the program is over a cap.

    :param time_limit_s: wall-clock limit of the whole call (hint, solve, replay), seconds.
    :param hint_seqs: extra named plans (joint actions per slot) to warm-start from.
    """
    t_start = time.perf_counter()
    check_size(core, b, max_size=max_size, max_memory_mb=max_memory_mb)
    from ortools.sat.python import cp_model

    if core.done[b] or not core.active[b].any():
        j, _, _ = replay(core, b, [])
        return ExactResult([], j, j, True, "EMPTY", 0.0, j, 0.0)
    prog = _Program(core, b, objective_scale)
    notes = list(prog.notes)
    # warm start: the best heuristic plan
    cands: dict[str, list[NDArray[np.int64]]] = dict(hint_seqs or {})
    if use_heuristic_hints:
        from planner.classical import GreedyPlanner, LawnmowerPlanner

        sc = core.model.scenario
        for name, cls in (("greedy", GreedyPlanner), ("lawnmower", LawnmowerPlanner)):
            cands[name] = _rollout(core, b, cls(sc))
        pomo = _pomo_plan(core, b)
        if pomo is not None:
            cands["pomo"] = pomo
    log.debug("exact: program and warm starts in %.1f s", time.perf_counter() - t_start)
    walk_bound = None
    if not prog.d and not prog.fs.random_events and use_walk_bound:
        relax = _WalkRelaxation(prog)
        # warm start: the move counts of the best heuristic plan (a feasible set of walks)
        best = max(cands.items(), key=lambda kv: replay(core, b, kv[1])[0], default=None)
        fixed = prog.hint_from_seq(best[1]) if best is not None else None
        if fixed is not None:
            key_of = {v.index: k for k, v in prog.y.items()}
            counts: dict[tuple[int, int, int], int] = {}
            for v in fixed:
                k = key_of.get(v.index)
                if k is not None and k[3]:
                    counts[(k[0], k[2], k[3])] = counts.get((k[0], k[2], k[3]), 0) + 1
            for k, v in relax.n.items():
                relax.md.AddHint(v, counts.get(k, 0))
        left = time_limit_s - (time.perf_counter() - t_start)
        walk_bound, walks = relax.solve(min(walk_time_share * left, left - 0.5), workers)
        log.debug("exact: walk relaxation %s at %.1f s", walk_bound, time.perf_counter() - t_start)
        if walks:
            cands["walks"] = _walks_to_seq(prog, walks)
        if walk_bound is not None:
            notes.append(f"walk relaxation bound {walk_bound:.6f}")
            # a valid cut: the program stops as soon as a plan reaches the relaxation's bound
            prog.cap_objective(walk_bound)
        if walk_bound is not None and use_ladder:
            left = time_limit_s - (time.perf_counter() - t_start)
            walk_bound = _ladder(
                prog,
                walk_bound,
                cands,
                notes,
                time.perf_counter() + ladder_time_share * left,
                workers,
                max(5.0, ladder_step_share * time_limit_s),
            )
        best_j = max((replay(core, b, s)[0] for s in cands.values()), default=-math.inf)
        if relax.counts and not (walk_bound is not None and _meets(best_j, walk_bound, prog)):
            # schedule exactly the relaxation's moves: when that is possible the plan has the
            # relaxation's value (its bound, when the relaxation was solved to optimality)
            left = time_limit_s - (time.perf_counter() - t_start)
            sched = prog.realise(relax.counts, min(5.0, 0.2 * left))
            if sched is not None:
                cands["walks-scheduled"] = sched
            if sched is None:
                left = time_limit_s - (time.perf_counter() - t_start)
                sched = prog.search_near(relax.counts, near_time_share * left)
                if sched is not None:
                    cands["walks-neighbourhood"] = sched
    log.debug("exact: heuristics done at %.1f s", time.perf_counter() - t_start)
    hint_j = None
    hint_from = ""
    scored = sorted(
        ((replay(core, b, s)[0], name, s) for name, s in cands.items()), key=lambda t: -t[0]
    )
    if (
        walk_bound is not None
        and scored
        and (
            scored[0][0] >= walk_bound - 2 * prog.err - 1e-9
            or walk_bound - scored[0][0] <= PROOF_REL_GAP * abs(scored[0][0])
        )
    ):
        # a plan meets the relaxation's bound: optimal, no search needed
        j, name, s = scored[0]
        _, blocked, _ = replay(core, b, s)
        if not blocked:
            return ExactResult(
                seq=s,
                objective_j=j,
                bound_j=max(walk_bound, j),
                optimal_proven=prog.battery_safe,
                status="OPTIMAL",
                solve_s=time.perf_counter() - t_start,
                model_j=j,
                rounding_j=2 * max(prog.err, relax.err),
                hint_j=j,
                hint_from=name,
                notes=notes + [f"the {name} plan meets the walk relaxation's bound"],
            )
    for j, name, s in scored:
        fixed = prog.hint_from_seq(s)
        if fixed is None:
            continue
        left = time_limit_s - (time.perf_counter() - t_start)
        full = prog.complete_hint(fixed, min(10.0, 0.2 * left))
        if full is not None:
            for i, v in full.items():
                prog.m.AddHint(prog.m.GetIntVarFromProtoIndex(i), v)
        else:  # not completed in time: hint the positions and moves only
            for v, k in fixed.items():
                prog.m.AddHint(v, k)
            notes.append(f"the {name} hint covers the moves only")
        hint_j, hint_from = j, name
        break
    solver = cp_model.CpSolver()
    p = solver.parameters
    p.max_time_in_seconds = max(time_limit_s - (time.perf_counter() - t_start), 0.1)
    p.num_workers = int(workers)
    p.interleave_search = int(workers) == 1  # a portfolio (LNS, core search) on one core
    p.linearization_level = 2
    p.max_memory_in_mb = int(max_memory_mb)
    p.random_seed = 0
    status = solver.Solve(prog.m)
    name = solver.StatusName(status)
    solve_s = time.perf_counter() - t_start
    if status not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
        if scored:
            j, hname, s = scored[0]
            notes.append(f"CP-SAT found no solution ({name}); returning the {hname} plan")
            # CP-SAT's bound is not meaningful without a solution: the relaxation's only
            bnd = None if prog.fs.random_events else walk_bound
            return ExactResult(
                s, j, bnd, False, name, solve_s, float("nan"), 2 * prog.err, j, hname, notes
            )
        raise SwarmplanError(f"exact: CP-SAT found no plan ({name}) within {time_limit_s} s")
    seq = prog.seq_from(lambda v: solver.BooleanValue(v))
    model_j = prog.j_of(lambda v: solver.Value(v))
    j, blocked, _ = replay(core, b, seq)
    bound = prog.const + solver.BestObjectiveBound() / objective_scale + prog.err
    proven = status == cp_model.OPTIMAL
    if abs(model_j - j) > 1e-6 or blocked:
        notes.append(
            f"replayed J {j:.9f} differs from the program's {model_j:.9f} (blocked {blocked})"
        )
        if status == cp_model.OPTIMAL:
            log.warning("exact: %s", notes[-1])
        proven = False
    if walk_bound is not None and walk_bound < bound:
        bound = walk_bound
    if walk_bound is not None and not blocked:
        proven = proven or j >= walk_bound - 2 * max(prog.err, relax.err) - 1e-9
    proven = proven and prog.battery_safe
    if prog.fs.random_events:
        notes.append("random joins/leaves are not planned: the scheduled part only")
        proven = False
        bound = None
    if bound is not None and bound < j - 1e-6:
        notes.append(f"bound {bound:.9f} below the plan's J {j:.9f}: dropped")
        log.warning("exact: %s", notes[-1])
        bound, proven = None, False
    if bound is not None:
        bound = max(bound, j)  # rounding noise only
        # proven within the relative gap tolerance, as MIP solvers define "optimal"
        if not blocked and prog.battery_safe and bound - j <= PROOF_REL_GAP * abs(j):
            if not proven:
                notes.append(f"proven within the relative gap tolerance {PROOF_REL_GAP:g}")
            proven = True
    return ExactResult(
        seq=seq,
        objective_j=j,
        bound_j=bound,
        optimal_proven=bool(proven),
        status=name,
        solve_s=solve_s,
        model_j=model_j,
        rounding_j=2 * prog.err,
        hint_j=hint_j,
        hint_from=hint_from,
        notes=notes,
    )


# ---------------------------------------------------------------------------- the planner
@register_planner("exact")
class ExactPlanner(FramePlanner):
    """The proven-optimal plan of the frame by CP-SAT (:func:`solve_cpsat`), per env.

    :param time_limit_s: wall-clock limit per env, seconds (default 60).
    :param workers: CP-SAT search workers (default 1: one core).
    :param max_size: cap on cells x slots x UAVs.
    :param max_memory_mb: cap on the memory estimated for the program (also CP-SAT's limit).
    :param objective_scale: integer units per unit of J.
    """

    def __init__(
        self,
        scenario,
        time_limit_s: float = 60.0,
        workers: int = 1,
        max_size: int = DEFAULT_MAX_SIZE,
        max_memory_mb: float = DEFAULT_MAX_MEMORY_MB,
        objective_scale: float = 1e7,
        **kwargs: Any,
    ) -> None:
        super().__init__(scenario)
        if not time_limit_s > 0:
            raise SwarmplanError(f"exact: time_limit_s must be > 0, got {time_limit_s}")
        if int(workers) < 1:
            raise SwarmplanError(f"exact: workers must be >= 1, got {workers}")
        self.time_limit_s = float(time_limit_s)
        self.workers = int(workers)
        self.max_size = int(max_size)
        self.max_memory_mb = float(max_memory_mb)
        self.objective_scale = float(objective_scale)
        self.last_method = "cpsat"
        self.optimal_proven = False
        self.results: list[ExactResult] = []

    def begin_frame(self, core: SwarmBatch) -> None:
        for b in range(core.B):  # refuse at once, before any solve
            check_size(core, b, max_size=self.max_size, max_memory_mb=self.max_memory_mb)
        self._start_slot = core.slot.copy()
        self.results = [
            solve_cpsat(
                core,
                b,
                time_limit_s=self.time_limit_s,
                workers=self.workers,
                objective_scale=self.objective_scale,
                max_size=self.max_size,
                max_memory_mb=self.max_memory_mb,
            )
            for b in range(core.B)
        ]
        self._seq = [r.seq for r in self.results]
        self.value = [r.objective_j for r in self.results]
        self.optimal_proven = all(r.optimal_proven for r in self.results)

    def plan(self, state: SwarmState | None = None) -> Plan:
        plan = super().plan(state)
        plan.extra["optimal_proven"] = self.optimal_proven
        plan.extra["solve_ms"] = self.solve_ms
        plan.extra["method"] = self.last_method
        if self.results:
            plan.extra["exact"] = self.results[0].report()
        return plan
