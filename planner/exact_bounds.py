"""``exact``'s bounds and the plans they give: the walk relaxation (each UAV's moves as the
edge counts of a connected walk, with the start-cell order cuts), the entry-profile ladder over
it, and the turning of relaxed walks into plans (see :mod:`planner.exact`)."""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.exact_dp import clone_envs, replay
from planner.exact_model import _TIME_UNITS_PER_S, _harmonic, _Program

__all__ = ["LADDER_MAX_DISTANCE", "PROOF_REL_GAP", "need_profile"]

log = logging.getLogger(__name__)

#: ``optimal_proven`` means bound - J <= PROOF_REL_GAP |J|: MIP solvers' definition of an optimal
#: solution (HiGHS' and CPLEX's default relative gap is 1e-4; this is 100 x stricter)
PROOF_REL_GAP = 1e-6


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
                    v = md.new_int_var(0, lmax, f"n{u}_{i}_{a}")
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
            md.add(sum(moves) <= lmax)
            used = 0.0 if fs.start[u] < 0 else float(core.time_used_s[b, u])
            cap = int(math.floor((core.t_max_s - used) * K + 1e-3))
            md.add(sum(time_terms) <= max(cap, 0))
            const += hover_c * slots  # every slot without a move is a hover
            st = {c: md.new_bool_var(f"s{u}_{c}") for c in starts}
            md.add_exactly_one(st.values())
            en = {c: md.new_bool_var(f"e{u}_{c}") for c in cells}
            md.add_exactly_one(en.values())
            for c in cells:
                md.add(sum(out[c]) - sum(inn[c]) == st.get(c, 0) - en[c])
                self.start[(u, c)] = st.get(c)
            # connectivity: one unit of flow from the start to every entered cell
            vis = {c: md.new_bool_var(f"v{u}_{c}") for c in cells}
            flow_in: dict[int, list[Any]] = {c: [] for c in cells}
            flow_out: dict[int, list[Any]] = {c: [] for c in cells}
            for (uu, i, a), v in self.n.items():
                if uu != u:
                    continue
                j = int(tgt[i, a])
                f = md.new_int_var(0, len(cells), f"f{u}_{i}_{a}")
                md.add(f <= len(cells) * v)
                flow_out[i].append(f)
                flow_in[j].append(f)
            for c in cells:
                md.add(sum(inn[c]) <= lmax * vis[c])
                src = md.new_int_var(0, len(cells), f"src{u}_{c}")
                if c in st:
                    md.add(src <= len(cells) * st[c])
                else:
                    md.add(src == 0)
                md.add(src + sum(flow_in[c]) - sum(flow_out[c]) == vis[c])
        self.entries = entries
        if order_cuts:
            self._add_order_cuts()
        strategic = core.strategic[b]
        rem = core.remaining[b]
        for c in range(core.n_cells):
            if strategic[c] or core.covered[b, c] or c not in entries or w.coverage == 0:
                continue
            cv = md.new_bool_var(f"cov{c}")
            md.add(cv <= sum(entries[c]))
            obj.append((cv, w.coverage))
            groups.append([w.coverage])
        R0 = int(rem.sum())
        served = []
        for c in (int(k) for k in np.flatnonzero(rem > 0)):
            sv = md.new_int_var(0, int(rem[c]), f"srv{c}")
            md.add(sv <= sum(entries.get(c, [])))
            served.append(sv)
        z = [md.new_bool_var(f"unmet{k}") for k in range(R0 + 1)]
        md.add_exactly_one(z)
        md.add(sum(k * z[k] for k in range(R0 + 1)) == R0 - sum(served))
        pen = not fs.ends_empty
        zc = []
        for k in range(R0 + 1):
            coef = w.strategic * (_harmonic(R0) - _harmonic(k)) - (w.unmet_demand * k if pen else 0)
            obj.append((z[k], coef))
            zc.append(coef)
        groups.append(zc)
        self.err = (
            sum(max((abs(round(c * scale) - c * scale) for c in g), default=0.0) for g in groups)
            + mv_err
        ) / scale
        self.const = const
        self.obj = obj
        md.maximize(sum(int(round(c * scale)) * v for v, c in obj))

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
            mv = md.new_bool_var(f"moved{u}")
            moves = [v for (uu, _i, _a), v in self.n.items() if uu == u]
            md.add(sum(moves) >= 1).only_enforce_if(mv)
            md.add(sum(moves) == 0).only_enforce_if(mv.negated())
            moved[u] = mv
            F[u] = md.new_int_var(0, max(fs.t_out[u] - 1, 0), f"F{u}")
            fl = []
            for a, v in outs.items():
                f = md.new_bool_var(f"first{u}_{a}")
                md.add(v >= 1).only_enforce_if(f)
                first[(u, a)] = f
                fl.append(f)
            md.add(sum(fl) == mv)
        for v in whole:
            sv = fs.start[v]
            for (u, i, a), n in self.n.items():
                if u != v and int(tgt[i, a]) == sv:
                    md.add(n == 0).only_enforce_if(moved[v].negated())
        for (u, a), f in first.items():
            v = holder.get(int(tgt[fs.start[u], a]))
            if v is None or v == u or v not in whole:
                continue
            md.add_implication(f, moved[v])
            md.add(F[u] >= F[v] + (1 if u < v else 0)).only_enforce_if(f)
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
                md.add(sum(lits) == k)
                continue
            dv = md.new_int_var(0, max(len(lits) * self.lmax, k), f"dev{c}")
            md.add(dv >= sum(lits) - k)
            md.add(dv >= k - sum(lits))
            if lo:  # dv is |entries - k| exactly where the lower bound needs it
                up = md.new_bool_var(f"devup{c}")
                md.add(dv <= sum(lits) - k).only_enforce_if(up)
                md.add(dv <= k - sum(lits)).only_enforce_if(up.negated())
            devs.append(dv)
        if hi is not None and hi > 0:
            md.add(sum(devs) <= hi)
        if lo:
            md.add(sum(devs) >= lo)

    def assignment_of(
        self, counts: dict[tuple[int, int, int], int], time_s: float
    ) -> list[int] | None:
        """A full assignment of the relaxation whose move counts are ``counts`` (a short solve
        with them fixed: the flows, first moves and coverage follow), or None."""
        cp = self.cp
        fx = self.md.clone()
        fx.clear_hints()
        for k, v in self.n.items():
            fx.add(fx.get_int_var_from_proto_index(v.index) == counts.get(k, 0))
        s = cp.CpSolver()
        s.parameters.max_time_in_seconds = max(time_s, 0.1)
        s.parameters.num_workers = 1
        if s.solve(fx) not in (cp.OPTIMAL, cp.FEASIBLE):
            return None
        n_vars = len(self.md.proto.variables)
        return [int(s.value(fx.get_int_var_from_proto_index(i))) for i in range(n_vars)]

    def hint(self, counts: dict[tuple[int, int, int], int], time_s: float) -> None:
        """Warm-start the relaxation from a plan's move counts: every variable when their full
        assignment is found in ``time_s``, the counts only otherwise."""
        full = self.assignment_of(counts, time_s)
        self.md.clear_hints()
        if full is None:
            for k, v in self.n.items():
                self.md.add_hint(v, counts.get(k, 0))
            return
        for i, val in enumerate(full):
            self.md.add_hint(self.md.get_int_var_from_proto_index(i), val)

    def exclude_counts(self, counts: dict[tuple[int, int, int], int]) -> None:
        """A no-good: the move counts ``counts`` (an unschedulable set of walks) are excluded."""
        md = self.md
        diff = []
        for k, v in self.n.items():
            b = md.new_bool_var("")
            md.add(v != counts.get(k, 0)).only_enforce_if(b)
            md.add(v == counts.get(k, 0)).only_enforce_if(b.negated())
            diff.append(b)
        md.add_bool_or(diff)

    def solve(
        self,
        time_s: float,
        workers: int,
        *,
        known_j: float | None = None,
        interleave: bool = True,
    ) -> tuple[float | None, dict[int, list[int]]]:
        """The bound on J (None: not proven within ``time_s``) and each UAV's walk (cells).
        With ``known_j`` (the J of a plan, > 0) the solve stops once its best solution is
        within half the proof tolerance of its bound (the plan's J sets the scale)."""
        s = self.cp.CpSolver()
        s.parameters.max_time_in_seconds = max(time_s, 0.1)
        gap_j = 0.5 * PROOF_REL_GAP * known_j - 2 * self.err if known_j is not None else 0.0
        if gap_j > 0:
            s.parameters.absolute_gap_limit = gap_j * self.prog.scale
        s.parameters.num_workers = workers
        # a portfolio on one core; without it, CP-SAT's default search, which finds the
        # walks of a restricted profile (the ladder) several times faster
        s.parameters.interleave_search = workers == 1 and interleave
        s.parameters.linearization_level = 2
        s.parameters.random_seed = 0
        st = s.solve(self.md)
        walks: dict[int, list[int]] = {}
        self.proven = st == self.cp.OPTIMAL
        self.infeasible = st == self.cp.INFEASIBLE
        self.counts: dict[tuple[int, int, int], int] = {}
        self.value_j = float("nan")
        if st not in (self.cp.OPTIMAL, self.cp.FEASIBLE):
            return None, walks  # CP-SAT's bound is not meaningful without a solution
        bound = self.const + s.best_objective_bound / self.prog.scale + self.err
        self.value_j = self.const + s.objective_value / self.prog.scale
        self.counts = {k: int(s.value(v)) for k, v in self.n.items()}
        tgt = self.prog.model.move_target
        for u in self.prog.fs.uavs:
            adj: dict[int, list[int]] = {}
            start = None
            for (uu, i, a), v in self.n.items():
                if uu == u:
                    adj.setdefault(i, []).extend([int(tgt[i, a])] * int(s.value(v)))
            for (uu, c), lit in self.start.items():
                if uu == u and lit is not None and s.boolean_value(lit):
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


def counts_of_seq(prog: _Program, seq: list[NDArray[np.int64]]) -> dict[tuple[int, int, int], int]:
    """The move counts ((u, cell, action) -> times) of a plan as the core flies it."""
    fixed = prog.hint_from_seq(seq)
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
        sched = prog.realise({k: n for k, n in new.items() if n}, min(2 * step_s, max(left, 0.2)))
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
