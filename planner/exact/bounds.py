"""``exact``'s bound: the walk relaxation (each UAV's moves as the edge counts of a connected
walk, with the start-cell order cuts; see :mod:`planner.exact.planner`). The searches over it (relaxed
walks flown as plans, the entry-profile ladder, the walk LNS) are in :mod:`planner.exact.ladder`."""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from planner.exact.model import _TIME_UNITS_PER_S, _harmonic, _Program

__all__ = ["PROOF_REL_GAP"]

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
