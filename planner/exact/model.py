"""``exact``'s time-expanded CP-SAT program of one frame (:class:`_Program`), the frame's
fixed schedule of joins and leaves (:func:`frame_schedule`) and the size caps
(:func:`check_size`); the model itself is described in :mod:`planner.exact.planner`.

Over ~500 lines, one job: :meth:`_Program.__init__` builds the program's variables and
constraints in one pass over shared index tables (reach sets, arcs, entries per cell and slot),
which the constraint groups read and extend in turn; cut into functions, each would take and
return a dozen of those tables. The early-end literals (:func:`_add_end`) and the plans searched
in the program (:mod:`planner.exact.plans`) are outside the class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.core import SwarmBatch
from sim.errors import SwarmplanError
from sim.grid import hop_distances

__all__ = [
    "DEFAULT_MAX_MEMORY_MB",
    "DEFAULT_MAX_SIZE",
    "ExactTooLargeError",
    "FrameSchedule",
    "check_size",
    "estimate_size",
    "frame_schedule",
]

DEFAULT_MAX_SIZE = 30_000  # cells x slots x UAVs
DEFAULT_MAX_MEMORY_MB = 4096
_BYTES_PER_ARC = 6_000  # measured: 10x10, U=10 (74 760 arcs) peaks at 506 MB RSS
_TIME_UNITS_PER_S = 1_000_000


class ExactTooLargeError(SwarmplanError, ValueError):
    """The exact program of this frame is over the size or memory cap (raised before building)."""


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
    return hop_distances(model.move_target, ok, [list(sources)])[0]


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


class _Program:
    """The CP-SAT model of env ``b``'s frame (see the module docstring); the plans searched in
    it (a plan's hint, a schedule of given move counts, ...) are in :mod:`planner.exact.plans`."""

    #: set by :func:`planner.exact.plans.realise`: its None proved no legal plan has the counts
    unschedulable: bool = False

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
                    self.x[(u, tau, c)] = md.new_bool_var(f"x{u}_{tau}_{c}")
                md.add_exactly_one([self.x[(u, tau, c)] for c in cells])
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
                        v = md.new_bool_var(f"y{u}_{tau}_{p}_{a}")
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
                    md.add(sum(outs) == self.x[(u, tau, p)])
                for c in reach[(u, tau + 1)]:
                    md.add(sum(into.get(c, [])) == self.x[(u, tau + 1, c)])
                groups.append(grp)
        self.enter = enter
        # ------------------------------------------------------------------ collisions
        for tau in range(1, H + 1):
            movers = fs.flying[tau - 1]
            for c in range(C):
                lits = [self.x[(v, tau, c)] for v in movers if (v, tau, c) in self.x]
                if len(lits) > 1:
                    md.add_at_most_one(lits)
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
                        md.add_at_most_one(arcs + hs)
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
                        md.add_implication(lc, lit.negated())
                    for i2 in range(i):
                        if occ[i2]:
                            md.add_bool_or(occ[i2]).only_enforce_if(lc)
                        else:
                            md.add(lc == 0)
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
                md.add(sum(terms) <= max(t_cap[u], 0))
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
                prev = md.new_constant(t0)
                self.T[(u, fs.t_in[u])] = prev
                hi = t0 + (fs.t_out[u] - fs.t_in[u]) * int(max(move_t.max(), hover_t))
                cap_abs = t0 + t_cap[u]
                for tau in range(fs.t_in[u], fs.t_out[u]):
                    nxt_T = md.new_int_var(0, hi, f"T{u}_{tau + 1}")
                    dts = [dt * v for v, _a, dt, _e in self.y_by.get((u, tau), []) if dt]
                    md.add(nxt_T == prev + sum(dts))
                    if hover_s_pos:
                        h = md.new_bool_var(f"h{u}_{tau}")
                        md.add(sum(hover_lit.get((u, tau), [])) == h)
                        md.add(nxt_T <= cap_abs).only_enforce_if(h.negated())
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
            md.add(sum(terms) <= int(math.floor((bat - low) * 1000)))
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
            cv = md.new_bool_var(f"cov{c}")
            md.add(cv <= sum(all_enter[c]))
            obj.append((cv, w.coverage))
            groups.append([w.coverage])
        R0 = int(rem.sum())
        served = []
        for c in (int(k) for k in np.flatnonzero(rem > 0)):
            s = md.new_int_var(0, int(rem[c]), f"srv{c}")
            md.add(s <= sum(all_enter.get(c, [])))
            served.append(s)
        z = [md.new_bool_var(f"unmet{k}") for k in range(R0 + 1)]
        md.add_exactly_one(z)
        md.add(sum(k * z[k] for k in range(R0 + 1)) == R0 - sum(served))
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
            _add_end(self, tau_end, complete_possible, tau_complete, tau_noact, obj, groups, z)
        self.const = const
        self.obj = obj
        self.err = (
            sum(max((abs(round(c * scale) - c * scale) for c in g), default=0.0) for g in groups)
            / scale
        )
        self.obj_expr = sum(int(round(c * scale)) * v for v, c in obj)
        md.maximize(self.obj_expr)

    def cap_objective(self, bound_j: float) -> None:
        """Add the valid cut "scaled objective <= that of J = ``bound_j``" (a proven bound)."""
        self.m.add(self.obj_expr <= int(math.floor((bound_j - self.const + self.err) * self.scale)))

    # ------------------------------------------------------------------ solutions
    def seq_from(self, val) -> list[NDArray[np.int64]]:
        seq = [np.zeros(self.core.U, dtype=np.int64) for _ in range(self.fs.H)]
        for (u, tau, _p, a), v in self.y.items():
            if a and val(v):
                seq[tau][u] = a
        return seq

    def j_of(self, val) -> float:
        return self.const + sum(c * val(v) for v, c in self.obj)


def _add_end(prog: _Program, tau_end, complete_possible, tau_complete, tau_noact, obj, groups, z):
    """End literals d[tau] (the frame has ended at or before boundary tau)."""
    md, fs, core, b = prog.m, prog.fs, prog.core, prog.b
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
        for (_u, tt, c), arcs in prog.enter.items():
            if tt == tau - 1:
                cum_enter[c].extend(arcs)
        if tau < tau_end:
            continue
        conds = []
        if tau >= tau_noact:
            gs = []
            for v in fs.flying[tau]:
                g = md.new_bool_var(f"g{v}_{tau}")
                Tv = prog.T[(v, tau)]
                md.add(Tv > thr).only_enforce_if(g)
                md.add(Tv <= thr).only_enforce_if(g.negated())
                gs.append(g)
            na = md.new_bool_var(f"noact{tau}")
            md.add_bool_and(gs).only_enforce_if(na)
            md.add_bool_or([g.negated() for g in gs]).only_enforce_if(na.negated())
            conds.append(na)
        if complete_possible and tau >= tau_complete:
            parts = []
            for c in range(C):
                if core.covered[b, c] and rem[c] == 0:
                    continue
                need = max(int(rem[c]), 0 if core.covered[b, c] else 1)
                lit = md.new_bool_var(f"cv{c}_{tau}")
                s = sum(cum_enter[c])
                md.add(s >= need).only_enforce_if(lit)
                md.add(s <= need - 1).only_enforce_if(lit.negated())
                parts.append(lit)
                cv_prev[c] = lit
            cp = md.new_bool_var(f"complete{tau}")
            md.add_bool_and(parts).only_enforce_if(cp)
            md.add_bool_or([p.negated() for p in parts]).only_enforce_if(cp.negated())
            conds.append(cp)
        d = md.new_bool_var(f"d{tau}")
        lits = conds + ([prev_d] if prev_d is not None else [])
        md.add_bool_or(lits).only_enforce_if(d)
        for lit in lits:
            md.add_implication(lit, d)
        # after the end every UAV hovers
        for v in fs.flying[tau]:
            moves = [y for y, a, _dt, _e in prog.y_by.get((v, tau), []) if a]
            if moves:
                md.add(sum(moves) == 0).only_enforce_if(d)
        prog.d[tau] = d
        prev_d = d
    if not prog.d:
        return
    # correction: the core pays |A_tau_end| hovers per slot left; the program |A_t| per slot
    hover_r = w.valid - w.energy * core._hover_e / core.model.energy_ref_j
    taus = sorted(prog.d)
    for i, tau in enumerate(taus):
        core_pays = (fs.H_full - tau) * len(fs.flying[tau])
        corr = hover_r * (core_pays - sum(len(fs.flying[t]) for t in range(tau, H)))
        if corr == 0.0:
            continue
        # f_tau = d_tau - d_{tau-1}
        obj.append((prog.d[tau], corr))
        if i > 0:
            obj.append((prog.d[taus[i - 1]], -corr))
        groups.append([corr])
        groups.append([corr])
    if fs.ends_empty:
        # the unmet penalty applies only when the frame ended before the swarm emptied
        last = prog.d[taus[-1]]
        R0 = len(z) - 1
        pk = []
        for k in range(1, R0 + 1):
            p = md.new_bool_var(f"pen{k}")
            md.add_bool_and([z[k], last]).only_enforce_if(p)
            md.add_bool_or([z[k].negated(), last.negated()]).only_enforce_if(p.negated())
            obj.append((p, -w.unmet_demand * k))
            pk.append(-w.unmet_demand * k)
        groups.append(pk)
