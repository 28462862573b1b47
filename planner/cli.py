"""``swarmplan train``, ``swarmplan train-shipped``, ``swarmplan plan``, ``swarmplan experiment``.

Heavy imports (torch, Stable-Baselines3) happen inside the handlers.
"""

from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

__all__ = ["register"]

LEARNERS = ("meta", "ppo", "a2c", "dqn", "shared", "pomo")
log = logging.getLogger(__name__)


def _refuse(problems: list[str]) -> None:
    """Stop with one line naming every bad flag and its range (checked before any work)."""
    if problems:
        from sim.errors import SwarmplanError

        raise SwarmplanError("; ".join(problems))


def _train(args: argparse.Namespace) -> int:
    _refuse(
        ([f"--episodes: {args.episodes} must be >= 1"] if args.episodes < 1 else [])
        + ([f"--seed: {args.seed} must be >= 0"] if args.seed < 0 else [])
    )
    from planner.training import train_any
    from sim.config import load_scenario

    sc = load_scenario(args.scenario)
    res = train_any(
        args.algo,
        sc,
        episodes=args.episodes,
        seed=args.seed,
        out=args.out,
        resume=args.resume,
        progress=not args.no_progress,
        args=args,
    )
    print(f"{res.run}: {res.samples} samples in {res.wall_s:.1f} s -> {res.policy_file}")
    return 0


def _train_shipped(args: argparse.Namespace) -> int:
    from planner.training import train_shipped

    _refuse(
        [f"--workers: {args.workers} must be >= 1 (learners trained side by side)"]
        if args.workers < 1
        else []
    )
    for algo, path in train_shipped(
        out=args.out, only=args.only, progress=not args.no_progress, workers=args.workers
    ).items():
        print(f"{algo}: {path} ({path.stat().st_size // 1024} KiB)")
    return 0


def _plan(args: argparse.Namespace) -> int:
    from planner.base import SwarmState, get_planner
    from sim.config import load_scenario
    from sim.errors import ScenarioError
    from sim.jsonio import dumps

    sc = load_scenario(args.scenario)
    if args.uavs is not None:
        if not 1 <= args.uavs <= sc.n_cells:
            raise ScenarioError([f"--uavs: {args.uavs} is out of range; allowed 1..{sc.n_cells}"])
        sc = sc.with_uavs(args.uavs)
    kwargs = {}
    if args.policy:
        kwargs["policy_path"] = args.policy
    if not args.time_limit_s > 0:
        raise ScenarioError([f"--time-limit-s: {args.time_limit_s} must be > 0 (seconds)"])
    if args.algo == "exact":  # the only planner with a search to bound
        kwargs["time_limit_s"] = args.time_limit_s
    planner = get_planner(args.algo, sc, **kwargs)
    t0 = time.perf_counter()
    plan = planner.plan(SwarmState.initial(sc))
    plan_ms = 1000.0 * (time.perf_counter() - t0)
    if args.json:
        print(dumps(plan.to_json()))
    else:
        p = plan.predicted
        print(
            f"{plan.algo}: {plan.n_uav} UAVs on {plan.grid[0]}x{plan.grid[1]}, planned in "
            f"{plan_ms:.0f} ms (search {planner.solve_ms:.0f} ms, "
            f"{plan.decision_ms:.2f} ms a decision)"
        )
        for k, v in p.items():
            print(f"  {k:24s} {v:.4g}")
        for u in plan.uavs:
            print(f"  uav {u.id}: " + " ".join(f"{r},{c}" for r, c in u.cells))
    return 0


def _experiment(args: argparse.Namespace) -> int:
    problems = (
        [f"--workers: {args.workers} must be >= 0 (0: in this process)"] if args.workers < 0 else []
    )
    if args.experiment == "paper" and not 1 <= args.seeds <= 1000:
        problems.append(f"--seeds: {args.seeds} is outside 1..1000 (seeds per learner)")
    _refuse(problems)
    from planner.experiments.jobs import parse_ray_address

    ray_address = parse_ray_address(args.ray_address)
    if args.experiment == "heldout":
        return _heldout(args, ray_address)
    from planner.experiments.paper.run import run_paper

    res = run_paper(
        seeds=args.seeds,
        scale=args.scale,
        out=Path(args.out),
        progress=not args.no_progress,
        workers=args.workers,
        ray_address=ray_address,
    )
    print(
        f"wrote {Path(args.out) / 'results.json'} and {len(res['figures'])} figures in {res['wall_s']:.1f} s"
    )
    return 0


def _heldout(args: argparse.Namespace, ray_address: str | None) -> int:
    import shlex
    import sys
    import time

    from planner.experiments.heldout.run import (
        SCALES,
        default_algos,
        file_cases,
        generated_cases,
        paper_cases,
        run_heldout,
    )

    scale = SCALES[args.scale]
    t0 = time.perf_counter()
    if args.scenarios:
        cases = file_cases(args.scenarios, n_uav=args.uavs)
    else:
        n = scale.cases if args.cases is None else args.cases
        cases = generated_cases(n, seed=args.seed, n_uav=args.uavs, **scale.generator)
    if args.include_paper:
        cases += paper_cases()
    algos = (
        default_algos(scale) if args.algos is None else [a.strip() for a in args.algos.split(",")]
    )
    limit = scale.time_limit_s if args.time_limit_s is None else args.time_limit_s
    doc = run_heldout(
        cases=cases,
        algos=list(algos),
        time_limit_s=limit,
        out=Path(args.out),
        workers=args.workers,
        ray_address=ray_address,
        progress=not args.no_progress,
        run_info={"command": "swarmplan " + shlex.join(sys.argv[1:]), "scale": args.scale},
        policies=_parse_policies(args.policies),
    )
    n_err = sum(c["error"] is not None for c in doc["cases"])
    print(
        f"wrote {Path(args.out) / 'results.json'} ({len(cases)} cases x "
        f"{len(doc['summary'])} planners, "
        f"{n_err} failures) in {time.perf_counter() - t0:.1f} s"
    )
    return 0


def _parse_policies(items: list[str] | None) -> dict[str, list[str]]:
    """``--policies ALGO=FILE[,FILE...]`` (repeatable) -> ``{algo: [files]}``."""
    out: dict[str, list[str]] = {}
    for item in items or []:
        algo, sep, files = item.partition("=")
        if not sep or not algo.strip() or not files.strip():
            _refuse([f"--policies: {item!r} is not ALGO=FILE[,FILE...]; e.g. pomo=a.pt,b.pt"])
        out.setdefault(algo.strip(), []).extend(f.strip() for f in files.split(",") if f.strip())
    return out


def register(sub: argparse._SubParsersAction) -> None:
    from planner.configs import add_config_args

    tr = sub.add_parser("train", help="train a learned planner (meta, ppo, a2c, dqn, shared, pomo)")
    tr.add_argument("--algo", choices=LEARNERS, required=True, help="learner")
    tr.add_argument("--scenario", default=None, help="scenario YAML/JSON (default: the paper's)")
    tr.add_argument(
        "--episodes",
        type=int,
        required=True,
        help="meta/shared: outer iterations (Algorithm 1 episodes, each a batch of frames); ppo/a2c/dqn: frames; pomo: policy-gradient updates",
    )
    tr.add_argument("--seed", type=int, default=0, help="seed of every generator")
    tr.add_argument("--out", default="runs", help="parent folder of the run directory")
    tr.add_argument(
        "--resume",
        action="store_true",
        help="continue the latest run with this scenario, algo and seed",
    )
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    # the learners' Config fields, each with its docstring as help (unset = the default)
    from planner.configs import MetaConfig, PomoConfig, SB3Config

    add_config_args(tr, MetaConfig, skip=("seed", "episodes"))
    names = {f for f in MetaConfig.__dataclass_fields__}
    _add_missing(tr, SB3Config, names)
    _add_missing(tr, PomoConfig, names | set(SB3Config.__dataclass_fields__), title="pomo")
    tr.set_defaults(func=_train)

    ts = sub.add_parser("train-shipped", help="retrain the policies shipped in planner/policies/")
    ts.add_argument(
        "--out", default=None, help="folder to write them to (default: planner/policies/)"
    )
    ts.add_argument("--only", nargs="*", choices=LEARNERS, default=None, help="only these learners")
    ts.add_argument("--no-progress", action="store_true")
    ts.add_argument(
        "--workers",
        type=int,
        default=2,
        help="learners trained side by side, one process each (default 2: the 2-core machine; "
        "1: one after the other)",
    )
    ts.set_defaults(func=_train_shipped)

    pl = sub.add_parser("plan", help="plan one time frame with a planner")
    pl.add_argument(
        "--algo",
        default="pomo",
        help="planner name (pomo, meta, shared, ppo, a2c, dqn, greedy, lawnmower, exact; default pomo)",
    )
    pl.add_argument(
        "--uavs", type=int, default=None, help="number of UAVs (default: the scenario's)"
    )
    pl.add_argument("--scenario", default=None, help="scenario YAML/JSON (default: the paper's)")
    pl.add_argument(
        "--policy", default=None, help="policy.pt of a training run (default: the shipped one)"
    )
    pl.add_argument("--json", action="store_true", help="print the plan as JSON")
    pl.add_argument(
        "--time-limit-s",
        type=float,
        default=60.0,
        help="search time limit of the exact planner, seconds (default 60; others ignore it)",
    )
    pl.set_defaults(func=_plan)

    ex = sub.add_parser("experiment", help="reproduce the paper's experiments")
    esub = ex.add_subparsers(dest="experiment", metavar="NAME", required=True)
    pa = esub.add_parser(
        "paper", help="figures 1-6, optimality gap, meta-RL adaptation (results.json + PNGs)"
    )
    pa.add_argument("--seeds", type=int, default=3, help="seeds per learner")
    pa.add_argument(
        "--scale",
        choices=("smoke", "full", "equal"),
        default="smoke",
        help="smoke: < 3 min (CI); full: docs/results.md; equal: every learner, pomo included, "
        "trains on the same budget of UAV decisions (planner.experiments.paper.jobs.EQUAL_SAMPLES)",
    )
    pa.add_argument("--out", required=True, help="output folder")
    pa.add_argument("--no-progress", action="store_true")
    _add_engine_args(pa)
    pa.set_defaults(func=_experiment)

    ho = esub.add_parser(
        "heldout",
        help="every planner on held-out layouts against exact (results.json + results.md)",
    )
    ho.add_argument(
        "--cases",
        type=int,
        default=None,
        help="generated cases (default: 3 smoke, 100 full); case k uses the evaluation seed "
        "EVAL_SEED_BASE + S + k of sim.generator",
    )
    ho.add_argument("--seed", type=int, default=0, help="S: the first evaluation case")
    ho.add_argument(
        "--scenarios",
        default=None,
        help="folder whose *.yaml/*.json files are the cases (instead of generated ones)",
    )
    ho.add_argument(
        "--uavs", type=int, default=None, help="U of every case (default: its uav.count)"
    )
    ho.add_argument(
        "--include-paper", action="store_true", help="add the paper's scenario at U = 4, 5, 6, 7"
    )
    ho.add_argument(
        "--algos",
        default=None,
        help="comma-separated planners (default: greedy,lawnmower,exact smoke; every one full)",
    )
    ho.add_argument(
        "--policies",
        action="append",
        default=None,
        metavar="ALGO=FILE[,FILE...]",
        help="also fly ALGO once per policy file (one per training seed) as ALGO#<seed>; "
        "results.json's training_seeds gives per-seed arrays, IQM and CIs over the seeds",
    )
    ho.add_argument(
        "--time-limit-s",
        type=float,
        default=None,
        help="time limit of each planner call, exact's search (default: 2 smoke, 30 full)",
    )
    ho.add_argument(
        "--scale",
        choices=("smoke", "full"),
        default="full",
        help="smoke: a few small cases (CI, < 3 min); full: 100 cases of 4x4..12x12",
    )
    ho.add_argument("--out", required=True, help="output folder (its jobs/ is the cache)")
    ho.add_argument("--no-progress", action="store_true")
    _add_engine_args(ho)
    ho.set_defaults(func=_experiment)


def _add_engine_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--ray-address",
        default=None,
        help="run every job as a Ray task: local (a private Ray), auto (this node's cluster), "
        "HOST:PORT (a cluster's head) or ray://HOST:PORT (Ray Client); default: local processes",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=2,
        help="local processes (0: in this process), or the CPUs of --ray-address local",
    )


def _add_missing(
    parser: argparse.ArgumentParser, cls: type, have: set[str], title: str = "ppo, a2c, dqn"
) -> None:
    import dataclasses

    from planner.configs import field_docs

    docs = field_docs(cls)
    group = parser.add_argument_group(f"{cls.__name__} ({title})")
    for f in dataclasses.fields(cls):
        if f.name in have or f.name in ("seed", "episodes"):
            continue
        group.add_argument(
            "--" + f.name.replace("_", "-"),
            dest=f.name,
            type=type(f.default),
            default=None,
            help=f"{docs.get(f.name, '')} (default: {f.default})",
        )
