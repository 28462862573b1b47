"""``swarmplan experiment heldout``: every planner on layouts it never saw, against ``exact``.

**Cases.** A case is a scenario and a swarm size U:

* generated (the default): ``--cases N --seed S`` gives the scenarios of
  :func:`sim.generator.generate_scenario` for the evaluation seeds ``EVAL_SEED_BASE + S + k``,
  k = 0..N-1 (:func:`sim.generator.eval_seeds`; training never uses these seeds); U is the
  generated one;
* ``--scenarios DIR``: every ``*.yaml`` / ``*.json`` file of DIR (sorted by name) is one case
  named after the file's stem; U is the file's ``uav.count``;
* ``--include-paper`` adds the paper's scenario at U = 4, 5, 6, 7 (named ``paper``).

``--uavs U`` sets U of every generated and file case.

**Jobs.** Each (case, planner) pair is one job of :mod:`planner.experiments.jobs` (local process pool or
Ray), cached in ``OUT/jobs`` under a key made of the case's name, U, the planner, and a hash of
the scenario's content, U, the planner, the time limit and the planner's code version
(:func:`planner_version`): a rerun with the same ``--out`` reuses every finished job whose code
did not change, and ``exact`` is solved once per case whatever the planners asked for.
``exact`` and ``greedy`` always run (the optimum and the baseline).

**One job** (:func:`fly_plan`): ``get_planner(algo, scenario, time_limit_s=T)`` (every planner
takes the keyword; those that search, exact, stop there), then one timed ``plan()`` call from
the start of the frame: ``decision_ms`` is the wall time of that whole call, adaptation and
search included. The planner's joint moves during that call are recorded and replayed in a
fresh :class:`~sim.core.SwarmBatch`; the replay gives ``objective_j`` (J of docs/objective.md,
the frame's return) and the metrics, the same way for every planner, joined UAVs included. A
planner that cannot run the case (a policy tied to another grid, a problem over exact's size
cap...) records ``error`` and the run goes on.

**Optimum.** ``optimum_j`` is J of exact's plan on the case (its replay, as for every planner),
``optimum_proven`` and ``bound_j`` its ``plan.extra["exact"]`` entries (``optimal_proven``,
``bound_j``; older exacts without that entry give ``plan.extra["optimal_proven"]`` and no
bound). Where exact is not proven, its plan may be beaten: a gap can be negative.

**Training seeds.** ``policies={"pomo": [p0, p1, ...]}`` (``--policies pomo=P0,P1,...``)
flies one learned planner once per policy file, each the result of one training seed: the
variants are named ``pomo#<seed>`` (the ``seed`` in the file's saved training config, else its
position in the list) and are scored like any planner. ``training_seeds`` of results.json then
holds, per algo and summary statistic, the per-seed array, its IQM and a 95 % bootstrap CI
over the seeds (:func:`planner.experiments.stats.summarize`), so a learner is judged over training seeds,
not one lucky run.

**Summary** per planner, over the cases it ran (its failures are counted, not scored):
``iqm_satisfaction`` and ``worst_satisfaction`` of demand satisfaction;
``iqm_energy_ratio_to_optimum`` = IQM of E / E_exact; ``iqm_j_gap_to_optimum`` = IQM of
(J_exact - J) / |J_exact|; ``p_improvement_over_greedy`` = [lo, estimate, hi] of P(J > J_greedy)
over the cases both ran, ties counting 1/2, with a 95 % bootstrap interval over cases
(:func:`planner.experiments.stats.probability_of_improvement`); ``iqm_energy_ratio_both_served``: the
energy ratio's IQM over the cases where both the planner and exact serve all demand;
``max_units_below_optimum``: the most demand units the planner left unserved beyond those exact's
plan leaves on one case (``demand_unmet_units`` of the two replays; negative: it served more
on every case; ``nan`` for job results without the field); ``cases_with_bound``: the cases
where exact's CP-SAT gave an upper bound B of J, ``proven_within_1pct`` those among them where
(B - J) / |B| <= 1 % (the planner's J then provably within 1 % of the optimum), and
``iqm_j_gap_to_bound`` the IQM of (B - J) / |B| (an upper bound of the true gap).
"""

from __future__ import annotations

import json
import logging
import re
import time
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from planner.experiments.heldout.jobs import _case_job, fly_plan
from planner.experiments.heldout.policies import Variant, policy_variants
from planner.experiments.heldout.report import render_markdown, summarize_cases, summarize_seeds
from planner.experiments.jobs import Job, JobCache, code_version, content_key, run_jobs
from sim.config import Scenario, load_scenario
from sim.errors import ScenarioError, SwarmplanError
from sim.jsonio import to_jsonable

if TYPE_CHECKING:
    pass

__all__ = [
    "PAPER_SIZES",
    "SCALES",
    "Case",
    "HeldoutScale",
    "file_cases",
    "fly_plan",
    "generated_cases",
    "paper_cases",
    "planner_version",
    "policy_variants",
    "Variant",
    "default_algos",
    "render_markdown",
    "run_heldout",
    "summarize_cases",
]

log = logging.getLogger(__name__)

PAPER_SIZES = (4, 5, 6, 7)
CASE_KEYS = (
    "scenario",
    "grid",
    "n_uav",
    "algo",
    "demand_satisfaction",
    "coverage",
    "energy_j",
    "demand_unmet_units",
    "objective_j",
    "optimum_j",
    "optimum_proven",
    "bound_j",
    "decision_ms",
    "error",
)
SUMMARY_KEYS = (
    "iqm_satisfaction",
    "worst_satisfaction",
    "iqm_energy_ratio_to_optimum",
    "iqm_j_gap_to_optimum",
    "p_improvement_over_greedy",
    "failures",
    "iqm_energy_ratio_both_served",
    "max_units_below_optimum",
    "cases_with_bound",
    "proven_within_1pct",
    "iqm_j_gap_to_bound",
)


@dataclass(frozen=True)
class HeldoutScale:
    """Defaults of one ``--scale`` (each can be overridden on the command line).

    :param cases: generated cases.
    :param time_limit_s: time limit of every planner call (exact's search), s.
    :param algos: planners (``None``: every registered planner, :func:`default_algos`).
    :param generator: keyword arguments of :func:`sim.generator.generate_scenario`.
    """

    cases: int
    time_limit_s: float
    algos: tuple[str, ...] | None
    generator: dict[str, Any] = field(default_factory=dict)


SCALES: dict[str, HeldoutScale] = {
    # CI: a few small cases, cheap planners, short searches (< 3 min on a loaded 2-core machine)
    "smoke": HeldoutScale(
        cases=3,
        time_limit_s=2.0,
        algos=("greedy", "lawnmower", "exact"),
        generator={"side": (4, 5), "uavs": (3, 4)},
    ),
    # docs/results.md: 100 cases of 4x4..12x12, every planner; exact stops at 30 s, which keeps
    # the run (plus --include-paper) near 30 min on 2 cores
    "full": HeldoutScale(cases=100, time_limit_s=30.0, algos=None),
}


def default_algos(scale: HeldoutScale) -> list[str]:
    """The planners of ``scale``: its list, or every registered planner (the classical ones and
    exact first)."""
    if scale.algos is not None:
        return list(scale.algos)
    from planner.base import planner_names

    first = ["greedy", "lawnmower", "exact"]
    return first + [a for a in planner_names() if a not in first]


@dataclass(frozen=True)
class Case:
    """One held-out case: ``scenario`` flown with ``n_uav`` UAVs at the start."""

    name: str
    scenario: Scenario
    n_uav: int


def _with_uavs(sc: Scenario, n_uav: int | None, where: str) -> Scenario:
    if n_uav is None:
        return sc
    if not 1 <= n_uav <= sc.n_cells:
        raise ScenarioError(
            [f"--uavs: {n_uav} is out of range for {where}; allowed 1..{sc.n_cells}"]
        )
    return sc.with_uavs(n_uav)


def generated_cases(
    n: int, *, seed: int = 0, n_uav: int | None = None, **generator: Any
) -> list[Case]:
    """``n`` generated cases from the evaluation seeds ``EVAL_SEED_BASE + seed + k``; ``n_uav``
    overrides U; ``generator``: keyword arguments of :func:`sim.generator.generate_scenario`."""
    from sim.generator import eval_seeds, generate_scenario

    if n < 0 or seed < 0:
        raise SwarmplanError(f"--cases {n} and --seed {seed} must be >= 0")
    out = []
    for s in eval_seeds(n, start=seed):
        sc = _with_uavs(generate_scenario(s, **generator), n_uav, f"gen-{s}")
        out.append(Case(sc.name, sc, sc.uav.count))
    return out


def file_cases(folder: str | Path, *, n_uav: int | None = None) -> list[Case]:
    """One case per ``*.yaml`` / ``*.json`` file of ``folder`` (sorted), named by its stem."""
    d = Path(folder)
    if not d.is_dir():
        raise SwarmplanError(
            f"--scenarios: {d} is not a folder; give a folder of .yaml/.json files"
        )
    files = sorted(p for p in d.iterdir() if p.suffix.lower() in (".yaml", ".json") and p.is_file())
    if not files:
        raise SwarmplanError(f"--scenarios: {d} holds no *.yaml or *.json file")
    out = []
    for p in files:
        sc = _with_uavs(load_scenario(p), n_uav, str(p))
        out.append(Case(p.stem, sc, sc.uav.count))
    return out


def paper_cases() -> list[Case]:
    """The paper's scenario at U = 4, 5, 6, 7."""
    return [Case("paper", Scenario().with_uavs(n), n) for n in PAPER_SIZES]


@cache
def planner_version(algo: str) -> str:
    """:func:`planner.experiments.jobs.code_version` of planner ``algo``: the module of its class and every
    module it imports, :mod:`planner.experiments.heldout.jobs` (the scoring), and its shipped policy
    ``planner/policies/<algo>.*``; editing one planner reruns only its jobs, editing the report
    or this module none."""
    from planner.base import get_planner

    try:
        module = type(get_planner(algo, Scenario())).__module__
    except Exception:  # a planner that cannot be built for the paper: version all the code
        return code_version()
    policies = tuple(sorted((Path(__file__).parents[2] / "policies").glob(f"{algo}.*")))
    return code_version(module, "planner.experiments.heldout.jobs", files=policies)


def _job(case: Case, algo: str, time_limit_s: float, variant: Variant | None = None) -> Job:
    data = case.scenario.model_dump(mode="json")
    kwargs: dict[str, Any] = {
        "scenario": data,
        "n_uav": case.n_uav,
        "algo": algo,
        "time_limit_s": float(time_limit_s),
    }
    version = planner_version(algo)
    name = algo
    if variant is not None:
        kwargs["policy_path"] = str(variant.path)
        version = content_key(version, variant.file_hash)
        name = variant.name
    h = content_key(data, case.n_uav, algo, float(time_limit_s), version)
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", case.name)[:60]
    tag = re.sub(r"[^A-Za-z0-9_.-]", "_", name)
    return Job(f"{stem}__u{case.n_uav}__{tag}__{h}", _case_job, kwargs)


# ------------------------------------------------------------------ the run
def _check_algos(algos: list[str]) -> list[str]:
    from planner.base import planner_names

    known = planner_names()
    bad = [a for a in algos if a not in known]
    if bad or not algos:
        raise SwarmplanError(
            f"--algos: {', '.join(bad) or '(none)'} unknown; choose from {','.join(known)}"
        )
    return list(dict.fromkeys(algos))


def run_heldout(
    *,
    cases: list[Case],
    algos: list[str],
    time_limit_s: float,
    out: Path,
    workers: int = 2,
    ray_address: str | None = None,
    progress: bool = False,
    run_info: dict[str, Any] | None = None,
    policies: dict[str, list[str]] | None = None,
) -> dict[str, Any]:
    """Run every planner of ``algos`` on every case; write ``out/results.json`` (the cases and
    the summary), ``out/results.md`` (the summary table) and ``out/run.json`` (how it ran).

    :returns: the document of results.json.
    """
    if not cases:
        raise SwarmplanError(
            "heldout: no cases; give --cases N > 0, --scenarios DIR or --include-paper"
        )
    if not time_limit_s > 0:
        raise SwarmplanError(f"--time-limit-s: {time_limit_s} must be > 0")
    algos = _check_algos(algos)
    variants = policy_variants(policies or {})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    run_algos = list(dict.fromkeys(["exact", "greedy", *algos]))
    jobs = {(i, a): _job(c, a, time_limit_s) for i, c in enumerate(cases) for a in run_algos}
    for v in variants:
        jobs.update({(i, v.name): _job(c, v.algo, time_limit_s, v) for i, c in enumerate(cases)})
    algos = algos + [v.name for v in variants]
    done = run_jobs(
        list(jobs.values()),
        cache=JobCache(out / "jobs"),
        workers=workers,
        ray_address=ray_address,
        progress=f"experiment heldout ({len(cases)} cases)" if progress else None,
    )
    res = {ia: done[j.key] for ia, j in jobs.items()}
    rows = []
    for i, c in enumerate(cases):
        ex = res[(i, "exact")]
        for a in algos:
            r = res[(i, a)]
            rows.append(
                {
                    "scenario": c.name,
                    "grid": [c.scenario.grid.rows, c.scenario.grid.cols],
                    "n_uav": c.n_uav,
                    "algo": a,
                    "demand_satisfaction": r["demand_satisfaction"],
                    "coverage": r["coverage"],
                    "energy_j": r["energy_j"],
                    "demand_unmet_units": r.get("demand_unmet_units"),
                    "objective_j": r["objective_j"],
                    "optimum_j": ex["objective_j"],
                    "optimum_proven": ex["proof"]["optimal_proven"]
                    if ex["error"] is None
                    else False,
                    "bound_j": ex["proof"]["bound_j"] if ex["error"] is None else None,
                    "decision_ms": r["decision_ms"],
                    "error": r["error"],
                }
            )
    summary = summarize_cases(res, n_cases=len(cases), algos=algos)
    doc = {"cases": rows, "summary": summary}
    if variants:
        doc["training_seeds"] = summarize_seeds(summary, variants)
    doc = to_jsonable(doc)  # nan (an empty statistic) -> null
    info = {
        **(run_info or {}),
        "n_cases": len(cases),
        "algos": algos,
        "time_limit_s": time_limit_s,
        "engine": "local" if ray_address is None else f"ray ({ray_address})",
        "workers": workers,
        "code_version": {a: planner_version(a) for a in run_algos},
        "policies": {v.name: str(v.path) for v in variants},
        "exact_proven": sum(
            bool(res[(i, "exact")].get("proof", {}).get("optimal_proven"))
            for i in range(len(cases))
        ),
        "exact_failed": sum(res[(i, "exact")]["error"] is not None for i in range(len(cases))),
        "wall_s": time.perf_counter() - t0,
    }
    (out / "results.json").write_text(json.dumps(doc, indent=2))
    (out / "run.json").write_text(json.dumps(info, indent=2))
    (out / "results.md").write_text(render_markdown(doc, info))
    return doc
