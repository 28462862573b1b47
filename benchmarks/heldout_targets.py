"""Issue 10's target figures from a ``swarmplan experiment heldout`` results.json.

``python -m benchmarks.heldout_targets OUT/results.json`` prints, as JSON, the summary of
:func:`planner.experiments.heldout.report.summarize_cases` (``max_units_below_optimum`` and
``iqm_energy_ratio_both_served`` included) and, where the run flew policy variants, the
training-seed summary, computed from the file's per-case rows alone: a run made by an older
commit (whose job cache keys differ) is scored by today's definitions without flying it again.
The run must list ``exact`` and ``greedy`` among its ``--algos`` (their rows are the optimum's
and the baseline's figures). Rows from before ``demand_unmet_units`` was recorded get it back:
0 where the row served all demand, else by flying that planner again on the case (``exact`` is
not flown again: its row keeps none). A case's scenario is rebuilt from its name:
``gen-<seed>`` is :func:`sim.generator.generate_scenario` of that seed (the default generator,
as ``--scale full`` uses), ``paper`` the paper's scenario.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from planner.experiments.heldout.report import summarize_cases, summarize_seeds
from sim.config import Scenario
from sim.generator import generate_scenario


def _scenario(name: str, n_uav: int) -> Scenario:
    sc = Scenario() if name == "paper" else generate_scenario(int(name.removeprefix("gen-")))
    return sc.with_uavs(n_uav)


def _fill_unmet(row: dict[str, Any], policies: dict[str, str], time_limit_s: float) -> None:
    if row.get("demand_unmet_units") is not None or row["error"] is not None:
        return
    if row["demand_satisfaction"] >= 1.0 - 1e-12:
        row["demand_unmet_units"] = 0
        return
    if row["algo"] == "exact":
        return
    from planner.base import get_planner
    from planner.experiments.heldout.run import fly_plan

    algo, _, _seed = row["algo"].partition("#")
    kwargs: dict[str, Any] = {"time_limit_s": time_limit_s}
    if row["algo"] in policies:
        kwargs["policy_path"] = policies[row["algo"]]
    sc = _scenario(row["scenario"], row["n_uav"])
    again = fly_plan(get_planner(algo, sc, **kwargs), sc, row["n_uav"])
    if abs(again["objective_j"] - row["objective_j"]) > 1e-6 * max(1.0, abs(row["objective_j"])):
        raise SystemExit(
            f"heldout_targets: {row['algo']} on {row['scenario']} (U={row['n_uav']}) flew "
            f"J {again['objective_j']:.6f} now, {row['objective_j']:.6f} in the run: not the "
            "same planner; rerun the benchmark instead"
        )
    row["demand_unmet_units"] = again["demand_unmet_units"]


def targets(doc: dict[str, Any], run: dict[str, Any] | None = None) -> dict[str, Any]:
    """The summaries of one results.json document and its run.json (module docstring)."""
    run = run or {}
    keys: list[tuple[str, int]] = []
    res: dict[tuple[int, str], dict[str, Any]] = {}
    for row in doc["cases"]:
        _fill_unmet(row, run.get("policies", {}), float(run.get("time_limit_s", 2.0)))
        case = (row["scenario"], row["n_uav"])
        if case not in keys:
            keys.append(case)
        res[(keys.index(case), row["algo"])] = row
    algos = list(dict.fromkeys(r["algo"] for r in doc["cases"]))
    if "exact" not in algos or "greedy" not in algos:
        raise SystemExit("heldout_targets: the run needs exact and greedy in its --algos")
    summary = summarize_cases(res, n_cases=len(keys), algos=algos)
    variants = [SimpleNamespace(algo=a.split("#")[0], name=a) for a in algos if "#" in a]
    out: dict[str, Any] = {"n_cases": len(keys), "summary": summary}
    if variants:
        out["training_seeds"] = summarize_seeds(summary, variants)
    return out


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not Path(args[0]).is_file():
        print("usage: python -m benchmarks.heldout_targets OUT/results.json", file=sys.stderr)
        return 2
    path = Path(args[0])
    run_file = path.with_name("run.json")
    run = json.loads(run_file.read_text()) if run_file.is_file() else {}
    print(json.dumps(targets(json.loads(path.read_text()), run), indent=2, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
