"""``swarmplan experiment paper``: the paper's figures 1-6, the energy optimality gap to
``exact``, and meta-RL's return after 0, 1 and K adaptation steps.

Every learner (meta, ppo, a2c, dqn, shared) is trained from scratch once per seed on the
paper's scenario (the task distribution of :mod:`planner.meta` for meta/shared; swarm sizes
3..7 on the paper's layout for the SB3 baselines) and then:

* **evaluated** with its deterministic planner on the paper's scenario for U = 4..7: demand
  satisfaction, energy on strategic and non-strategic cells, the return J, and the optimality
  gap ``(E - E_exact) / E_exact`` of the energy;
* **re-adapted** while the swarm changes 4 -> 5 -> 3 (``phase_episodes`` frames each): the SB3
  learners keep learning; meta re-adapts from its meta-weights with one inner step per frame
  on each of the first ``READAPT_STEPS`` frames after each change; shared is used as it is.
  ``readaptation_episodes`` counts the frames after a change until the 5-frame moving average
  of the *gain* (return minus the return of hovering all frame with that swarm size, which
  removes the constant ``w_valid n M``) is back at 90 % of its mean over the last 10 frames
  before the change (1 when there was no gain to recover);
* ``episodes_to_converge``: frames of training until the moving average of the training return
  is 95 % of the way from its first to its final value (final: mean of the last 10 %). For
  meta/shared a training iteration flies ``tasks_per_batch * envs_per_task * (K + 1)`` frames.

The classical planners and exact are deterministic: their per-seed arrays repeat one value.
Results are per-seed arrays with IQM and a 95 % bootstrap CI (:mod:`planner.stats`).
The jobs (one per learner and seed, one per fixed planner), their cache in ``out/jobs`` and the
engines that run them (a local process pool, or Ray) live in :mod:`planner.jobs`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner.configs import MetaConfig, SB3Config
from planner.jobs import Job, JobCache, run_jobs
from planner.stats import iqm, summarize
from sim.jsonio import to_jsonable

__all__ = [
    "run_paper",
    "render_markdown",
    "SCALES",
    "episodes_to_converge",
    "readaptation_episodes",
]

log = logging.getLogger(__name__)

LEARNERS = ("meta", "ppo", "a2c", "dqn", "shared")
ALGOS = ("meta", "ppo", "a2c", "dqn", "shared", "greedy", "lawnmower", "exact")
SIZES = (4, 5, 6, 7)
CHANGES = (4, 5, 3)
#: meta re-adapts with one inner step on each of the first READAPT_STEPS frames after a change
#: (its inner learning rate was meta-trained for K steps; many more single-frame steps diverge)
READAPT_STEPS = 5

SCALES: dict[str, dict[str, Any]] = {
    "smoke": {
        "meta": MetaConfig(episodes=6, tasks_per_batch=8, envs_per_task=2),
        "shared": MetaConfig(episodes=10, tasks_per_batch=8, envs_per_task=2),
        "sb3": SB3Config(episodes=10),
        "phase_episodes": 4,
        "exact_time_limit_s": 0.5,
        "meta_eval_steps": (0, 1, 2),
    },
    "full": {
        "meta": MetaConfig(episodes=300, tasks_per_batch=16, envs_per_task=4, outer_lr=3e-3),
        "shared": MetaConfig(episodes=600, tasks_per_batch=16, envs_per_task=4),
        "sb3": SB3Config(episodes=600),
        "phase_episodes": 60,
        "exact_time_limit_s": 10.0,
        "meta_eval_steps": (0, 1, 3),
    },
}


def _smooth(x: np.ndarray, w: int) -> np.ndarray:
    w = max(1, min(w, len(x)))
    c = np.cumsum(np.insert(np.asarray(x, float), 0, 0.0))
    out = np.empty(len(x))
    for i in range(len(x)):
        lo = max(0, i - w + 1)
        out[i] = (c[i + 1] - c[lo]) / (i + 1 - lo)
    return out


def episodes_to_converge(curve: list[float], frames_per_point: float = 1.0) -> float:
    """Frames until the moving average reaches 95 % of the way from its start to its end."""
    x = np.asarray(curve, float)
    if len(x) < 2:
        return float(frames_per_point * len(x))
    s = _smooth(x, max(3, len(x) // 20))
    final = float(x[-max(1, len(x) // 10) :].mean())
    start = float(s[0])
    target = start + 0.95 * (final - start)
    hit = np.flatnonzero(s >= target) if final >= start else np.flatnonzero(s <= target)
    k = int(hit[0]) if len(hit) else len(x) - 1
    return float((k + 1) * frames_per_point)


def readaptation_episodes(gain: list[float], change_at: int, phase: int) -> float:
    """Frames after ``change_at`` until the 5-frame mean of the gain (return minus the return
    of hovering all frame with that swarm) is >= 90 % of its mean over the 10 frames before
    the change; ``phase`` (the whole phase) when never; 1 when the gain before was <= 0."""
    x = np.asarray(gain, float)
    pre = float(x[max(0, change_at - 10) : change_at].mean())
    if pre <= 0:
        return 1.0
    post = x[change_at : change_at + phase]
    for k in range(len(post)):
        if post[max(0, k - 4) : k + 1].mean() >= 0.9 * pre:
            return float(k + 1)
    return float(phase)


# ------------------------------------------------------------------ jobs (run in worker processes)
def _batched_adaptivity(algo: str, policy: Path, phase: int, seed: int) -> list[float]:
    import torch

    from planner.meta import _data, _inner_step, load_policy
    from planner.nets import rollout
    from sim.config import Scenario
    from sim.core import SwarmBatch
    from sim.model import SystemModel

    net, params, blob = load_policy(policy)
    cfg = MetaConfig(
        **{k: v for k, v in blob["config"].items() if k in MetaConfig.__dataclass_fields__}
    )
    model = SystemModel.from_scenario(Scenario())
    core = SwarmBatch(model, 1, n_slots=max(CHANGES))
    gen = torch.Generator().manual_seed(seed)
    out: list[float] = []
    for n_uav in CHANGES:
        fast, batched = params, False
        for e in range(phase):
            core.reset(n_active=n_uav)
            r = rollout(core, net, fast, n_tasks=1, gamma=cfg.gamma, batched=batched, generator=gen)
            out.append(float(r.episode_return[0]))
            if algo == "meta" and e < READAPT_STEPS:
                with torch.no_grad():
                    new = _inner_step(net, cfg, fast, batched, _data(r), create_graph=False)
                if all(torch.isfinite(v).all() for v in new.values()):
                    fast, batched = new, True
    return out


def _sb3_adaptivity(model, phase: int, seed: int) -> list[float]:
    from planner.sb3 import SwarmTaskWrapper, _callback
    from sim.config import Scenario
    from sim.env import StrategicCoverageEnv

    wrapper = SwarmTaskWrapper(
        StrategicCoverageEnv(Scenario()),
        rng=np.random.default_rng(seed),
        schedule=lambda e: CHANGES[min(e // phase, len(CHANGES) - 1)],
    )
    model.set_env(wrapper)
    cb = _callback(None, wrapper, phase * len(CHANGES), None, 0, lambda: None)
    total = phase * len(CHANGES) * 24 * max(CHANGES)  # upper bound; the callback stops first
    model.learn(total_timesteps=total, callback=cb, reset_num_timesteps=False)
    return [float(e["episode_return"]) for e in wrapper.episodes[: phase * len(CHANGES)]]


def _evaluate(planner, sc) -> dict[str, dict[str, float]]:
    from planner.evaluate import evaluate_planner

    return {str(n): evaluate_planner(planner, sc, n) for n in SIZES}


def _learner_job(algo: str, seed: int, scale: str) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    from planner.base import Planner
    from planner.learned import MetaPlanner, SharedPlanner
    from sim.config import Scenario

    sc = Scenario()
    S = SCALES[scale]
    t0 = time.perf_counter()
    res: dict[str, Any] = {"algo": algo, "seed": seed}
    with tempfile.TemporaryDirectory() as tmp:
        if algo in ("meta", "shared"):
            from planner.meta import train_batched

            cfg = dataclasses.replace(S[algo], seed=seed)
            tr = train_batched(sc, cfg, algo=algo, out=tmp)
            per_it = (
                cfg.tasks_per_batch
                * cfg.envs_per_task
                * ((cfg.adapt_steps + 1) if algo == "meta" else 1)
            )
            curve = [h["charts/episode_return"] for h in tr.history]
            res["episodes_to_converge"] = episodes_to_converge(curve, per_it)
            res["updates_to_converge"] = episodes_to_converge(curve, 1)
            res["train_curve"] = curve
            res["train_samples"], res["train_wall_s"] = tr.samples, tr.wall_s
            policy = tr.policy_file
            planner: Planner = (MetaPlanner if algo == "meta" else SharedPlanner)(
                sc, policy_path=policy, seed=seed
            )
            res["eval"] = _evaluate(planner, sc)
            res["adapt_curve"] = _batched_adaptivity(algo, policy, S["phase_episodes"], seed)
            if algo == "meta":
                steps = S["meta_eval_steps"]
                res["meta_steps"] = {
                    str(n): {
                        str(k): _one_return(
                            MetaPlanner(sc, policy_path=policy, adapt_steps=k, seed=seed), sc, n
                        )
                        for k in steps
                    }
                    for n in SIZES
                }
                res["visits_u4"] = _visits(planner, sc, 4)
        else:
            from planner.learned import SB3Planner
            from planner.sb3 import train_sb3

            cfg = dataclasses.replace(S["sb3"], seed=seed)
            tr = train_sb3(sc, cfg, algo=algo, out=tmp)
            curve = [h["episode_return"] for h in tr.history]
            res["episodes_to_converge"] = episodes_to_converge(curve, 1)
            res["updates_to_converge"] = float("nan")
            res["train_curve"] = curve
            res["train_samples"], res["train_wall_s"] = tr.samples, tr.wall_s
            cls = {c.algo: c for c in SB3Planner.__subclasses__()}[algo]
            planner = cls(sc, policy_path=tr.policy_file)
            res["eval"] = _evaluate(planner, sc)
            res["adapt_curve"] = _sb3_adaptivity(tr.model, S["phase_episodes"], seed)
    res["wall_s"] = time.perf_counter() - t0
    return res


def _one_return(planner, sc, n: int) -> float:
    from planner.evaluate import evaluate_planner

    return evaluate_planner(planner, sc, n)["return"]


def _visits(planner, sc, n: int) -> list[int]:
    from planner.base import SwarmState

    plan = planner.plan(SwarmState.initial(sc, n))
    rows, cols = plan.grid
    v = np.zeros(rows * cols, dtype=int)
    for u in plan.uavs:
        cells = u.cells
        for a, b in zip(cells, cells[1:], strict=False):
            if a != b:
                v[b[0] * cols + b[1]] += 1
    return v.tolist()


def _fixed_job(algo: str, scale: str) -> dict[str, Any]:
    from planner.base import SwarmState, get_planner
    from sim.config import Scenario

    sc = Scenario()
    t0 = time.perf_counter()
    kw = {"time_limit_s": SCALES[scale]["exact_time_limit_s"]} if algo == "exact" else {}
    res: dict[str, Any] = {"algo": algo, "eval": {}, "proof": {}}
    for n in SIZES:
        from planner.evaluate import evaluate_planner

        p = get_planner(algo, sc, **kw)
        res["eval"][str(n)] = evaluate_planner(p, sc, n)
        if algo == "exact":
            plan = get_planner(algo, sc, **kw).plan(SwarmState.initial(sc, n))
            res["proof"][str(n)] = {
                "optimal_proven": plan.extra["optimal_proven"],
                "method": plan.extra["method"],
            }
    res["wall_s"] = time.perf_counter() - t0
    return res


# ------------------------------------------------------------------ assembly
def run_paper(
    *,
    seeds: int,
    scale: str,
    out: Path,
    progress: bool = False,
    workers: int = 2,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Run the experiment and write ``out/results.json`` and the six figures.

    :param workers: local processes (or the CPUs of a private Ray, ``ray_address="local"``).
    :param ray_address: ``None``: the local process pool; else run every job as a Ray task
        (see :func:`planner.jobs.run_jobs`).
    """
    if scale not in SCALES:
        from sim.errors import SwarmplanError

        raise SwarmplanError(f"--scale {scale!r} is unknown; choose smoke or full")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    specs = [("fixed", a, 0) for a in ("exact", "greedy", "lawnmower")]
    specs += [("learn", a, s) for s in range(seeds) for a in LEARNERS]
    jobs = [
        Job(f"{scale}__{a}__{s}", _fixed_job, {"algo": a, "scale": scale})
        if kind == "fixed"
        else Job(f"{scale}__{a}__{s}", _learner_job, {"algo": a, "seed": s, "scale": scale})
        for kind, a, s in specs
    ]
    # finished jobs of an interrupted run of the same scale are reused from out/jobs
    done = run_jobs(
        jobs,
        cache=JobCache(out / "jobs"),
        workers=workers,
        ray_address=ray_address,
        progress=f"experiment paper ({scale})" if progress else None,
    )
    results: dict[tuple[str, int], dict[str, Any]] = {
        (a, s): done[job.key] for (_, a, s), job in zip(specs, jobs, strict=True)
    }
    doc = _assemble(results, seeds=seeds, scale=scale)
    doc["wall_s"] = time.perf_counter() - t0
    doc["figures"] = _figures(results, doc, seeds=seeds, out=out)
    (out / "results.json").write_text(json.dumps(to_jsonable(doc), indent=2))
    (out / "results.md").write_text(render_markdown(doc))
    return doc


def _hover_return(n_uav: int) -> float:
    """J of a frame in which every UAV hovers (the do-nothing baseline of re-adaptation)."""
    from sim.config import Scenario
    from sim.core import SwarmBatch
    from sim.model import SystemModel

    core = SwarmBatch(SystemModel.from_scenario(Scenario()), 1, n_slots=n_uav)
    core.reset(n_active=n_uav)
    ret = 0.0
    while not core.done[0]:
        r, res = core.step(np.zeros((1, n_uav), dtype=np.int64))
        ret += float(r.sum())
    return ret


def _assemble(results: dict, *, seeds: int, scale: str) -> dict[str, Any]:
    S = SCALES[scale]
    exact = results[("exact", 0)]
    algos: dict[str, Any] = {}
    for a in ALGOS:
        runs = (
            [results[(a, s)] for s in range(seeds)] if a in LEARNERS else [results[(a, 0)]] * seeds
        )
        by: dict[str, Any] = {}
        for n in SIZES:
            k = str(n)
            ev = [r["eval"][k] for r in runs]
            e_exact = exact["eval"][k]["energy_j"]
            by[k] = {
                "satisfaction": summarize([e["demand_satisfaction"] for e in ev]),
                "coverage": summarize([e["coverage"] for e in ev]),
                "energy_strategic_j": summarize([e["energy_strategic_j"] for e in ev]),
                "energy_non_strategic_j": summarize([e["energy_non_strategic_j"] for e in ev]),
                "energy_j": summarize([e["energy_j"] for e in ev]),
                "return": summarize([e["return"] for e in ev]),
                "optimality_gap": summarize([(e["energy_j"] - e_exact) / e_exact for e in ev]),
            }
        entry: dict[str, Any] = {"by_uavs": by}
        if a in LEARNERS:
            P = S["phase_episodes"]
            entry["episodes_to_converge"] = summarize([r["episodes_to_converge"] for r in runs])
            entry["updates_to_converge"] = summarize([r["updates_to_converge"] for r in runs])
            readapt = {}
            base = np.repeat([_hover_return(n) for n in CHANGES], P)
            for i in (1, 2):
                vals = [
                    readaptation_episodes(list(np.asarray(r["adapt_curve"]) - base), i * P, P)
                    for r in runs
                ]
                readapt[f"{CHANGES[i - 1]}->{CHANGES[i]}"] = summarize(vals)
            entry["readaptation_episodes"] = readapt
            entry["train_samples_per_s"] = summarize(
                [r["train_samples"] / max(r["train_wall_s"], 1e-9) for r in runs]
            )
        algos[a] = entry
    meta_runs = [results[("meta", s)] for s in range(seeds)]
    steps = [str(k) for k in S["meta_eval_steps"]]
    meta_steps = {
        str(n): {k: summarize([r["meta_steps"][str(n)][k] for r in meta_runs]) for k in steps}
        for n in SIZES
    }
    return {
        "scale": scale,
        "seeds": seeds,
        "sizes": list(SIZES),
        "changes": list(CHANGES),
        "config": {
            k: (
                dataclasses.asdict(v)
                if dataclasses.is_dataclass(v) and not isinstance(v, type)
                else v
            )
            for k, v in S.items()
        },
        "algorithms": algos,
        "exact": exact["proof"],
        "meta_adaptation": {"steps": [int(k) for k in steps], "return": meta_steps},
    }


def _figures(results: dict, doc: dict, *, seeds: int, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sim.config import Scenario

    sc = Scenario()
    files: list[str] = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        files.append(name)

    # 1. visits per cell, meta, U = 4, seed 0
    v = np.array(results[("meta", 0)]["visits_u4"]).reshape(sc.grid.rows, sc.grid.cols)
    fig, ax = plt.subplots(figsize=(4.5, 4))
    im = ax.imshow(v, cmap="viridis")
    for r in range(sc.grid.rows):
        for c in range(sc.grid.cols):
            strat = any(tuple(s.cell) == (r, c) for s in sc.strategic)
            ax.text(
                c,
                r,
                f"{v[r, c]}{'*' if strat else ''}",
                ha="center",
                va="center",
                color="w" if v[r, c] < v.max() / 2 else "k",
            )
    ax.set_title("Fig. 1: visits per cell, one frame\n(meta, U=4; * strategic)", fontsize=10)
    fig.colorbar(im, ax=ax)
    save(fig, "fig1_visits_heatmap.png")

    # 2. adaptivity
    fig, ax = plt.subplots(figsize=(7, 4))
    P = doc["config"]["phase_episodes"]
    for a in LEARNERS:
        curves = np.array([results[(a, s)]["adapt_curve"] for s in range(seeds)])
        mid = np.array([iqm(curves[:, i]) for i in range(curves.shape[1])])
        ax.plot(_smooth(mid, 5), label=a)
    for i in (1, 2):
        ax.axvline(i * P, color="grey", ls="--")
    ax.set_xlabel("episode (swarm 4 -> 5 -> 3 UAVs)")
    ax.set_ylabel("frame return (IQM over seeds, 5-episode mean)")
    ax.set_title("Fig. 2: adaptivity to joins and leaves")
    ax.legend()
    save(fig, "fig2_adaptivity.png")

    def per_size(metric: str, fname: str, title: str, ylabel: str) -> None:
        fig, ax = plt.subplots(figsize=(6, 4))
        for a in ALGOS:
            by = doc["algorithms"][a]["by_uavs"]
            y = [by[str(n)][metric]["iqm"] for n in SIZES]
            lo = [by[str(n)][metric]["ci95"][0] for n in SIZES]
            hi = [by[str(n)][metric]["ci95"][1] for n in SIZES]
            ax.errorbar(
                SIZES,
                y,
                yerr=[np.subtract(y, lo), np.subtract(hi, y)],
                marker="o",
                capsize=3,
                label=a,
            )
        ax.set_xlabel("number of UAVs")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.set_xticks(SIZES)
        ax.legend(fontsize=7)
        save(fig, fname)

    per_size(
        "energy_strategic_j",
        "fig3_energy_strategic.png",
        "Fig. 3: energy on strategic cells",
        "energy (J)",
    )
    per_size(
        "energy_non_strategic_j",
        "fig4_energy_non_strategic.png",
        "Fig. 4: energy on non-strategic cells",
        "energy (J)",
    )
    per_size(
        "satisfaction",
        "fig5_demand_satisfaction.png",
        "Fig. 5: demand satisfaction",
        "share of demand served",
    )

    fig, ax = plt.subplots(figsize=(6, 4))
    ys = [doc["algorithms"][a]["episodes_to_converge"]["iqm"] for a in LEARNERS]
    lo = [doc["algorithms"][a]["episodes_to_converge"]["ci95"][0] for a in LEARNERS]
    hi = [doc["algorithms"][a]["episodes_to_converge"]["ci95"][1] for a in LEARNERS]
    ax.bar(LEARNERS, ys, yerr=[np.subtract(ys, lo), np.subtract(hi, ys)], capsize=4)
    ax.set_yscale("log")
    ax.set_ylabel("episodes (frames) to 95 % of final return")
    ax.set_title("Fig. 6: convergence speed")
    save(fig, "fig6_convergence.png")
    return files


def render_markdown(doc: dict[str, Any]) -> str:
    """The results tables of ``results.json`` as Markdown (IQM [95 % CI] over seeds)."""

    def f(s: dict[str, Any], fmt: str = "{:.3g}", scale: float = 1.0) -> str:
        lo, hi = s["ci95"]
        return (
            f"{fmt.format(s['iqm'] * scale)} [{fmt.format(lo * scale)}, {fmt.format(hi * scale)}]"
        )

    lines = [
        f"scale `{doc['scale']}`, {doc['seeds']} seeds, wall time {doc.get('wall_s', float('nan')):.0f} s",
        "",
    ]
    for metric, title, fmt, scale in (
        ("satisfaction", "Demand satisfaction (fig. 5)", "{:.3f}", 1.0),
        ("energy_strategic_j", "Energy on strategic cells, kJ (fig. 3)", "{:.1f}", 1e-3),
        ("energy_non_strategic_j", "Energy on non-strategic cells, kJ (fig. 4)", "{:.1f}", 1e-3),
        ("energy_j", "Total energy, kJ", "{:.1f}", 1e-3),
        ("optimality_gap", "Energy optimality gap (E - E_exact) / E_exact", "{:+.3f}", 1.0),
        ("coverage", "Coverage (share of cells visited)", "{:.2f}", 1.0),
        ("return", "Return J (docs/objective.md)", "{:.1f}", 1.0),
    ):
        lines += [
            f"### {title}",
            "",
            "| algo | " + " | ".join(f"U={n}" for n in doc["sizes"]) + " |",
        ]
        lines += ["|---" * (len(doc["sizes"]) + 1) + "|"]
        for a, e in doc["algorithms"].items():
            lines.append(
                f"| {a} | "
                + " | ".join(f(e["by_uavs"][str(n)][metric], fmt, scale) for n in doc["sizes"])
                + " |"
            )
        lines.append("")
    lines += ["### Convergence (fig. 6) and re-adaptation (fig. 2)", ""]
    lines += [
        "| algo | episodes (frames) to converge | updates to converge | re-adapt 4->5 | re-adapt 5->3 | train samples/s |"
    ]
    lines += ["|---|---|---|---|---|---|"]
    for a, e in doc["algorithms"].items():
        if "episodes_to_converge" not in e:
            continue
        r = e["readaptation_episodes"]
        upd = (
            "n/a"
            if not np.isfinite(e["updates_to_converge"]["iqm"])
            else f(e["updates_to_converge"], "{:.0f}")
        )
        lines.append(
            f"| {a} | {f(e['episodes_to_converge'], '{:.0f}')} | {upd} | {f(r['4->5'], '{:.0f}')} | "
            f"{f(r['5->3'], '{:.0f}')} | {f(e['train_samples_per_s'], '{:.0f}')} |"
        )
    lines += ["", "### Meta-RL return J after k adaptation steps", ""]
    steps = doc["meta_adaptation"]["steps"]
    lines += [
        "| U | " + " | ".join(f"k={k}" for k in steps) + " |",
        "|---" * (len(steps) + 1) + "|",
    ]
    for n, row in doc["meta_adaptation"]["return"].items():
        lines.append(f"| {n} | " + " | ".join(f(row[str(k)], "{:.1f}") for k in steps) + " |")
    lines += ["", "### Exact planner", ""]
    for n, p in doc["exact"].items():
        lines.append(f"- U={n}: method `{p['method']}`, optimality proven: {p['optimal_proven']}")
    return "\n".join(lines) + "\n"
