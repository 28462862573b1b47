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

**Start-cell order cuts** (:meth:`_WalkRelaxation._add_order_cuts`): a start cell is held
until its UAV leaves it, so a UAV that never moves keeps every other UAV out of its start cell,
and with F_u the slot of u's first move, a first move of u into v's start cell needs
F_u >= F_v + [u < v]; a cycle of such first moves (a swap, a rotation), which the relaxation
would otherwise allow and the core blocks, is infeasible. Valid for every legal plan.

**The entry-profile ladder** (:func:`planner.exact.bounds._ladder`, after the relaxation's
first solve). The profile of a plan is how often it enters each cell; the profile without a
wasted move (:func:`need_profile`: each uncovered cell once, each strategic cell its unmet
demand) is the best there can be. The ladder restricts the relaxation to the walks at L1
distance <= k = 0, 1, 2 from it, takes its best walks, schedules exactly their move counts in
the program (:func:`planner.exact.plans.realise`) and excludes the count vectors it cannot schedule (or
has scheduled) before trying the next best. A scheduled plan that meets the bound ends the
search. When the walks within distance k are used up with every exclusion proven (the
scheduling solve said INFEASIBLE, or the plan was kept), every better plan lies at distance
>= k + 1: the relaxation restricted to that gives a new valid bound (never below the best plan
kept). Each relaxation solve of the ladder gets at most ``ladder_step_share`` of the time
limit; one that finds nothing ends it. On the paper's scenario the plan without a wasted
move exists at U = 6 and 7 (29 moves) and the ladder finds it in a few seconds; at U = 4 and
5 the distance-0 walks are infeasible and the next bound is met by the search.

**Walk LNS** (:func:`planner.exact.bounds._walk_lns`, when nothing has met the bound yet): the
walks of 3 UAVs near each other are re-planned in the relaxation with every other UAV's move
counts fixed, scheduled exactly, and kept when the plan is better; the group's first UAV goes
round the swarm. A primal heuristic only (10x10, U = 10: from pomo's 262.016 to 262.216-262.416
in 120 s).

**Warm start**: the best (by replayed J) of the greedy, lawnmower, pomo (the learned planner
with a wide sampling search, :data:`POMO_HINT_SAMPLES`) and walk plans is completed
into a full assignment (a CP-SAT solve with its moves fixed, and hovers after the core ends
the frame) and given as the hint of the full search, which gets the time left. The walk
relaxation is warm-started the same way, from a full assignment of the best plan's move
counts, so it has a solution (and a bound) from the start. The searches stop once their gap is
within half the proof tolerance.

**Bounds**: ``max_size`` caps cells x slots x UAVs (default 30 000: 10x10, U = 10, M = 24 is
24 000) and ``max_memory_mb`` the memory estimated from the number of arcs; both are checked
before anything is built and raise :class:`ExactTooLargeError`. CP-SAT's ``max_memory_in_mb``
is set too. One search worker by default.

``solve_dp`` (dynamic programming over joint states) is kept as the reference the tests
compare the program with on small cases.

Modules: :mod:`planner.exact.model` (the frame's schedule, the size caps, the time-expanded
program), :mod:`planner.exact.plans` (plans in the program: hints, their completion, exact
schedules of given move counts, the search near a relaxation), :mod:`planner.exact.bounds` (the
walk relaxation and its cuts), :mod:`planner.exact.ladder` (the ladder, walks to plans, the
walk LNS), :mod:`planner.exact.dp` (the DP reference and the replay), and this one (the warm
starts, :func:`solve_cpsat` that runs them all, the planner).

This file is over ~500 lines because this docstring is the program's specification (~140
lines, kept beside the code that follows it); the code is ~420 lines.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.base import FramePlanner, Plan, SwarmState, register_planner
from planner.exact.bounds import PROOF_REL_GAP, _WalkRelaxation
from planner.exact.dp import _rollout, clone_envs, replay, solve_dp
from planner.exact.ladder import (
    LADDER_MAX_DISTANCE,
    _ladder,
    _meets,
    _walk_lns,
    _walks_to_seq,
    counts_of_seq,
    need_profile,
)
from planner.exact.model import (
    DEFAULT_MAX_MEMORY_MB,
    DEFAULT_MAX_SIZE,
    ExactTooLargeError,
    FrameSchedule,
    _Program,
    check_size,
    estimate_size,
    frame_schedule,
)
from planner.exact.plans import complete_hint, hint_from_seq, realise, search_near
from sim.core import SwarmBatch
from sim.errors import SwarmplanError

__all__ = [
    "DEFAULT_MAX_MEMORY_MB",
    "DEFAULT_MAX_SIZE",
    "LADDER_MAX_DISTANCE",
    "PROOF_REL_GAP",
    "ExactPlanner",
    "ExactResult",
    "ExactTooLargeError",
    "FrameSchedule",
    "check_size",
    "clone_envs",
    "estimate_size",
    "frame_schedule",
    "need_profile",
    "replay",
    "solve_cpsat",
    "solve_dp",
]

log = logging.getLogger(__name__)

#: pomo's sampled rollouts per symmetry for the warm start, by problem size (cells x UAV
#: slots): a wide search where it is cheap (about 2 s on the paper's 5 x 5 with 7 UAVs)
POMO_HINT_SAMPLES = ((200, 256), (800, 64))


#: below this time limit (s) the hint is pomo's own bounded search, not the wide one (which
#: takes seconds on its own: a 0.5 s call took ~5 s)
POMO_WIDE_HINT_MIN_S = 10.0


def _pomo_plan(
    core: SwarmBatch, b: int, time_limit_s: float = 60.0
) -> list[NDArray[np.int64]] | None:
    """The learned planner's best sampled plan from env ``b``'s state, as a warm start (a
    primal only: optimality is never taken from it, only from a bound that it meets). ``None``
    when the shipped policy cannot be loaded. The wide search (:data:`POMO_HINT_SAMPLES`) only
    when the call has at least :data:`POMO_WIDE_HINT_MIN_S` seconds."""
    from planner.baselines.learned import PolicyError

    size = core.n_cells * core.U
    samples = next((s for cap, s in POMO_HINT_SAMPLES if size <= cap), None)
    if time_limit_s < POMO_WIDE_HINT_MIN_S:
        samples = None
    try:
        from planner.pomo.planner import PomoPlanner

        planner = PomoPlanner(core.model.scenario, samples=samples)
    except (PolicyError, SwarmplanError, OSError) as err:
        log.info("exact: no pomo warm start (%s)", err)
        return None
    return _rollout(core, b, planner)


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
    ladder_step_share: float = 0.25,
    use_lns: bool = True,
    lns_time_share: float = 0.6,
    lns_step_share: float = 0.025,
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
        from planner.baselines.classical import GreedyPlanner, LawnmowerPlanner

        sc = core.model.scenario
        for name, cls in (("greedy", GreedyPlanner), ("lawnmower", LawnmowerPlanner)):
            cands[name] = _rollout(core, b, cls(sc))
        pomo = _pomo_plan(core, b, time_limit_s)
        if pomo is not None:
            cands["pomo"] = pomo
    log.debug("exact: program and warm starts in %.1f s", time.perf_counter() - t_start)
    walk_bound = None
    if not prog.d and not prog.fs.random_events and use_walk_bound:
        relax = _WalkRelaxation(prog)
        # warm start: the move counts of the best heuristic plan (a feasible set of walks)
        best = max(cands.items(), key=lambda kv: replay(core, b, kv[1])[0], default=None)
        if best is not None and hint_from_seq(prog, best[1]) is not None:
            left = time_limit_s - (time.perf_counter() - t_start)
            relax.hint(counts_of_seq(prog, best[1]), min(5.0, 0.05 * left))
        left = time_limit_s - (time.perf_counter() - t_start)
        walk_bound, walks = relax.solve(
            min(walk_time_share * left, left - 0.5),
            workers,
            known_j=replay(core, b, best[1])[0] if best is not None else None,
        )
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
            sched = realise(prog, relax.counts, min(5.0, 0.2 * left))
            if sched is not None:
                cands["walks-scheduled"] = sched
            if use_lns and walk_bound is not None:
                left = time_limit_s - (time.perf_counter() - t_start)
                _walk_lns(
                    prog,
                    walk_bound,
                    cands,
                    notes,
                    time.perf_counter() + lns_time_share * left,
                    max(1.0, lns_step_share * time_limit_s),
                )
            if sched is None:
                left = time_limit_s - (time.perf_counter() - t_start)
                sched = search_near(prog, relax.counts, near_time_share * left)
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
        fixed = hint_from_seq(prog, s)
        if fixed is None:
            continue
        left = time_limit_s - (time.perf_counter() - t_start)
        full = complete_hint(prog, fixed, min(10.0, 0.2 * left))
        if full is not None:
            for i, v in full.items():
                prog.m.add_hint(prog.m.get_int_var_from_proto_index(i), v)
        else:  # not completed in time: hint the positions and moves only
            for v, k in fixed.items():
                prog.m.add_hint(v, k)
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
    gap_j = 0.5 * PROOF_REL_GAP * hint_j - 2 * prog.err if hint_j is not None else 0.0
    if gap_j > 0:  # stop once proven within the tolerance (the rounding included)
        p.absolute_gap_limit = gap_j * objective_scale
    status = solver.solve(prog.m)
    name = solver.status_name(status)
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
    seq = prog.seq_from(lambda v: solver.boolean_value(v))
    model_j = prog.j_of(lambda v: solver.value(v))
    j, blocked, _ = replay(core, b, seq)
    bound: float | None = prog.const + solver.best_objective_bound / objective_scale + prog.err
    proven = status == cp_model.OPTIMAL
    if abs(model_j - j) > 1e-6 or blocked:
        notes.append(
            f"replayed J {j:.9f} differs from the program's {model_j:.9f} (blocked {blocked})"
        )
        if status == cp_model.OPTIMAL:
            log.warning("exact: %s", notes[-1])
        proven = False
    if walk_bound is not None and bound is not None and walk_bound < bound:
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
        elif proven and bound - j > 2 * prog.err + 1e-9:
            # CP-SAT's OPTIMAL after its gap limit is not a proof beyond the tolerance
            proven = False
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
