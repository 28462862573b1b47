"""Adaptivity of a planner after a join or a leave inside the frame (issue 10, target 6).

``python -m planner.pomo.eval --cases N --algos pomo,greedy,exact --out FILE.json``;
``python -m planner.pomo.eval --heldout DIR`` reads ``swarmplan experiment heldout``'s
``DIR/results.json`` and prints issue 10's targets 1-3 for ``pomo`` (:func:`heldout_targets`).

**Cases.** For each evaluation seed ``EVAL_SEED_BASE + k`` (:func:`sim.generator.eval_seeds`,
never trained on) the generated scenario without its own schedule is flown by the ``greedy``
plan up to slot ``s = round(0.4 M)``; the state there is read off the core (cells, time and
battery used, unmet demand, covered cells). Then one event happens: on even k the
highest-index UAV leaves, on odd k a new UAV joins at the first free launch cell. The paper's
scenario at U = 4..7 is added the same way (even U: a leave, odd U: a join).

**Score.** Every planner plans from that state (``Planner.plan(state)``, as the service does);
its moves are replayed in a fresh core from the state, and ``j_from_state`` is the return from
there to the end of the frame (docs/objective.md); ``unmet_demand`` is what is left unserved at
the end. The target compares each planner's
``j_from_state`` with exact's: ``gap = (J_exact - J) / |J_exact|``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner.base import SwarmState, get_planner, state_to_core
from sim.config import Scenario, parse_scenario
from sim.core import SwarmBatch
from sim.generator import eval_seeds, generate_scenario
from sim.model import SystemModel

__all__ = ["replan_cases", "j_from_state", "run", "heldout_targets"]

log = logging.getLogger(__name__)


def _state_of(core: SwarmBatch) -> SwarmState:
    cols = core.model.cols
    rc = lambda k: (int(k // cols), int(k % cols))  # noqa: E731
    act = np.flatnonzero(core.active[0])
    bat = core.model.scenario.uav.battery_j
    return SwarmState(
        cells={int(u): rc(core.pos[0, u]) for u in act},
        slot=int(core.slot[0]),
        remaining_demand={
            rc(k): int(core.remaining[0, k]) for k in np.flatnonzero(core.strategic[0])
        },
        visited=frozenset(rc(k) for k in np.flatnonzero(core.covered[0])),
        time_used_s={int(u): float(core.time_used_s[0, u]) for u in act},
        battery_fraction={int(u): float(core.battery_j[0, u] / bat) for u in act},
    )


def replan_cases(n: int, *, start: int = 0, paper: bool = True) -> list[dict[str, Any]]:
    """``[{"name", "event", "scenario", "state"}]``: mid-frame states just after a leave or a
    join (module docstring)."""
    from planner.baselines.classical import GreedyPlanner

    raw: list[tuple[str, Scenario, str]] = []
    for k, seed in enumerate(eval_seeds(n, start=start)):
        raw.append((f"gen-{seed}", generate_scenario(seed), "leave" if k % 2 == 0 else "join"))
    if paper:
        for u in (4, 5, 6, 7):
            raw.append((f"paper-U{u}", Scenario().with_uavs(u), "leave" if u % 2 == 0 else "join"))
    out = []
    for name, sc, event in raw:
        d = sc.model_dump()
        d["swarm"]["schedule"] = []
        d["uav"]["max_count"] = min(sc.uav.count + 1, sc.n_cells)
        sc = parse_scenario(d)
        model = SystemModel.from_scenario(sc)
        core = SwarmBatch(model, 1)
        core.reset()
        greedy = GreedyPlanner(sc)
        stop = round(0.4 * sc.mission.slots)
        while not core.done[0] and core.slot[0] < stop:
            core.step(greedy.actions(core))
        if core.done[0]:
            continue
        st = _state_of(core)
        cells = dict(st.cells)
        if event == "leave" and len(cells) > 1:
            cells.pop(max(cells))
        else:
            event = "join"
            used = set(cells.values())
            free = [(r, c) for r, c in sc.start_cells() if (r, c) not in used]
            new_id = max(cells) + 1
            if not free or new_id >= sc.uav.max_count:
                continue
            cells[new_id] = free[0]
        keep = set(cells)
        state = SwarmState(
            cells=cells,
            slot=st.slot,
            remaining_demand=st.remaining_demand,
            visited=st.visited,
            time_used_s={u: t for u, t in st.time_used_s.items() if u in keep},
            battery_fraction={u: b for u, b in st.battery_fraction.items() if u in keep},
        )
        out.append({"name": name, "event": event, "scenario": sc, "state": state})
    return out


def j_from_state(planner: Any, state: SwarmState) -> tuple[float, dict[str, float], float]:
    """Plan from ``state`` and replay the plan's moves from there: the return to the end of the
    frame, the final metrics and the wall time of the plan call (ms)."""
    calls: list[tuple[int, np.ndarray]] = []
    inner = planner.actions

    def recording(core: Any) -> np.ndarray:
        a = inner(core)
        calls.append((id(core), np.array(a, dtype=np.int64, copy=True)))
        return a

    planner.actions = recording
    try:
        t0 = time.perf_counter()
        planner.plan(state)
        ms = 1000.0 * (time.perf_counter() - t0)
    finally:
        del planner.actions
    last = calls[-1][0] if calls else None
    moves = [a[0] for i, a in calls if i == last]
    core = state_to_core(planner.model, state)
    ret, i = 0.0, 0
    while not core.done[0]:
        a = moves[i] if i < len(moves) else np.zeros(core.U, dtype=np.int64)
        r, _ = core.step(np.asarray(a, dtype=np.int64).reshape(1, core.U))
        ret += float(r.sum())
        i += 1
    return ret, {k: float(v[0]) for k, v in core.metrics().items()}, ms


def run(
    *, n: int, algos: list[str], time_limit_s: float, out: Path | None = None
) -> dict[str, Any]:
    """Every planner on every replan case; returns ``{"cases": [...], "summary": {...}}``."""
    rows = []
    for case in replan_cases(n):
        row: dict[str, Any] = {"name": case["name"], "event": case["event"]}
        for algo in algos:
            kw = {"time_limit_s": time_limit_s} if algo == "exact" else {}
            p = get_planner(algo, case["scenario"], **kw)
            j, m, ms = j_from_state(p, case["state"])
            row[algo] = {
                "j_from_state": j,
                "unmet_demand": m["unmet_demand"],
                "ms": ms,
            }
            if algo == "exact":
                row[algo]["optimal_proven"] = bool(getattr(p, "optimal_proven", False))
        rows.append(row)
        log.info("%s", row)
    summary: dict[str, Any] = {}
    if "exact" in algos:
        for algo in algos:
            gaps = np.array(
                [
                    (r["exact"]["j_from_state"] - r[algo]["j_from_state"])
                    / max(abs(r["exact"]["j_from_state"]), 1e-9)
                    for r in rows
                ]
            )
            summary[algo] = {
                "mean_gap": float(gaps.mean()),
                "max_gap": float(gaps.max()),
                "share_within_2pct": float(np.mean(gaps <= 0.02)),
            }
        summary["exact_proven"] = float(np.mean([r["exact"]["optimal_proven"] for r in rows]))
    doc = {"cases": rows, "summary": summary}
    if out is not None:
        Path(out).write_text(json.dumps(doc, indent=1))
    return doc


def heldout_targets(results: dict[str, Any], algo: str = "pomo") -> dict[str, Any]:
    """Targets 1-3 of issue 10 for ``algo`` from a heldout ``results.json`` document.

    Per case: ``algo``'s satisfaction, ``E / E_exact`` over the cases where both serve all
    demand, ``(J_exact - J) / |J_exact|``, and whether J beats greedy's. Where exact did not
    prove its plan, its J is only the best *it* found; the gap to the best plan known
    (``max(J_exact, J)``) is reported beside it.
    """
    from planner.experiments.stats import iqm, probability_of_improvement

    by: dict[tuple[str, int], dict[str, Any]] = {}
    for c in results["cases"]:
        by.setdefault((c["scenario"], c["n_uav"]), {})[c["algo"]] = c
    rows = [v for v in by.values() if algo in v and "exact" in v and "greedy" in v]
    rows = [v for v in rows if v[algo]["error"] is None and v["exact"]["error"] is None]
    if not rows:
        raise ValueError(
            f"results: no case has {algo!r}, 'exact' and 'greedy' all without error; run "
            f"`swarmplan experiment heldout` with --algos {algo},greedy,exact"
        )
    sat = np.array([v[algo]["demand_satisfaction"] for v in rows])
    sat_x = np.array([v["exact"]["demand_satisfaction"] for v in rows])
    j = np.array([v[algo]["objective_j"] for v in rows])
    jx = np.array([v["exact"]["objective_j"] for v in rows])
    jg = np.array([v["greedy"]["objective_j"] for v in rows])
    proven = np.array([bool(v["exact"]["optimum_proven"]) for v in rows])
    both = (sat >= 1.0 - 1e-9) & (sat_x >= 1.0 - 1e-9)
    e_ratio = np.array([v[algo]["energy_j"] / max(v["exact"]["energy_j"], 1e-9) for v in rows])
    gap = (jx - j) / np.maximum(np.abs(jx), 1e-9)
    best = np.maximum(jx, j)
    gap_best = (best - j) / np.maximum(np.abs(best), 1e-9)
    pi = probability_of_improvement(j, jg)
    return {
        "cases": len(rows),
        "exact_proven": int(proven.sum()),
        "iqm_satisfaction": float(iqm(sat)),
        "worst_satisfaction": float(sat.min()),
        "cases_below_exact_satisfaction": int(np.sum(sat < sat_x - 1e-9)),
        "iqm_energy_ratio_both_serve_all": float(iqm(e_ratio[both])) if both.any() else None,
        "cases_both_serve_all": int(both.sum()),
        "iqm_j_gap_to_exact": float(iqm(gap)),
        "iqm_j_gap_to_exact_proven_only": float(iqm(gap[proven])) if proven.any() else None,
        "iqm_j_gap_to_best_known": float(iqm(gap_best)),
        "share_beats_greedy": float(np.mean(j > jg + 1e-9)),
        "p_improvement_over_greedy": pi,
        "share_beats_exact": float(np.mean(j > jx + 1e-9)),
    }


def _main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=20, help="generated evaluation cases")
    ap.add_argument("--algos", default="pomo,greedy,exact", help="planners, comma separated")
    ap.add_argument("--time-limit-s", type=float, default=10.0, help="exact's time limit (s)")
    ap.add_argument("--out", default=None, help="JSON file to write")
    ap.add_argument("--heldout", default=None, help="a heldout run's folder: print targets 1-3")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.heldout:
        doc = json.loads((Path(args.heldout) / "results.json").read_text())
        try:
            targets = heldout_targets(doc)
        except ValueError as err:
            print(f"--heldout {args.heldout}: {err}")
            return 2
        print(json.dumps(targets, indent=1, default=str))
        return 0
    doc = run(
        n=args.cases,
        algos=[a.strip() for a in args.algos.split(",")],
        time_limit_s=args.time_limit_s,
        out=Path(args.out) if args.out else None,
    )
    print(json.dumps(doc["summary"], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main())
