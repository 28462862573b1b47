"""The experiment's jobs: what one worker process computes for one learner and seed, or for one
fixed planner, and the constants and scales they share (:mod:`planner.experiments.paper.run` runs them,
:mod:`planner.experiments.paper.report` turns their results into ``results.json``, figures and tables).

Each job is a module-level function returning a JSON-able dict (see :class:`planner.experiments.jobs.Job`).
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner.configs import MetaConfig, PomoConfig, SB3Config

__all__ = [
    "LEARNERS",
    "ALGOS",
    "SIZES",
    "CHANGES",
    "READAPT_STEPS",
    "SCALES",
    "smooth",
    "episodes_to_converge",
    "learner_job",
    "fixed_job",
]

LEARNERS = ("meta", "ppo", "a2c", "dqn", "shared", "pomo")
ALGOS = ("meta", "ppo", "a2c", "dqn", "shared", "pomo", "greedy", "lawnmower", "exact")
SIZES = (4, 5, 6, 7)
CHANGES = (4, 5, 3)
#: meta re-adapts with one inner step on each of the first READAPT_STEPS frames after a change
#: (its inner learning rate was meta-trained for K steps; many more single-frame steps diverge)
READAPT_STEPS = 5

#: the budget of every learner at ``--scale equal``, in UAV decisions: the shipped recipes
#: (planner.training.SHIPPED) stopped there. 250,000 keeps 5 seeds of the three SB3 learners
#: (about 850 decisions/s each) within about 40 min on 2 cores. pomo's schedule (curriculum,
#: learning-rate decay) spans EQUAL_SAMPLES // 5,000 updates, more than the budget lets it fly
#: (its recipe averages about 22,000 decisions per update): the budget ends every run
EQUAL_SAMPLES = 250_000

SCALES: dict[str, dict[str, Any]] = {
    "smoke": {
        "meta": MetaConfig(episodes=6, tasks_per_batch=8, envs_per_task=2),
        "shared": MetaConfig(episodes=10, tasks_per_batch=8, envs_per_task=2),
        "sb3": SB3Config(episodes=10),
        "pomo": PomoConfig(episodes=2, instances=2, rollouts=4, max_side=6),
        "phase_episodes": 4,
        "exact_time_limit_s": 0.5,
        "meta_eval_steps": (0, 1, 2),
    },
    "full": {
        "meta": MetaConfig(episodes=300, tasks_per_batch=16, envs_per_task=4, outer_lr=3e-3),
        "shared": MetaConfig(episodes=600, tasks_per_batch=16, envs_per_task=4),
        "sb3": SB3Config(episodes=600),
        "pomo": PomoConfig(episodes=600),
        "phase_episodes": 60,
        "exact_time_limit_s": 10.0,
        "meta_eval_steps": (0, 1, 3),
    },
    "equal": {
        "meta": MetaConfig(
            episodes=10**6,
            samples=EQUAL_SAMPLES,
            tasks_per_batch=16,
            envs_per_task=4,
            adapt_steps=1,
            outer_lr=3e-3,
        ),
        "shared": MetaConfig(
            episodes=10**6, samples=EQUAL_SAMPLES, tasks_per_batch=16, envs_per_task=4
        ),
        "sb3": SB3Config(episodes=10**6, samples=EQUAL_SAMPLES),
        "pomo": PomoConfig(episodes=EQUAL_SAMPLES // 5_000, samples=EQUAL_SAMPLES),
        "phase_episodes": 60,
        "exact_time_limit_s": 10.0,
        "meta_eval_steps": (0, 1, 3),
    },
}


def smooth(x: np.ndarray, w: int) -> np.ndarray:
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
    s = smooth(x, max(3, len(x) // 20))
    final = float(x[-max(1, len(x) // 10) :].mean())
    start = float(s[0])
    target = start + 0.95 * (final - start)
    hit = np.flatnonzero(s >= target) if final >= start else np.flatnonzero(s <= target)
    k = int(hit[0]) if len(hit) else len(x) - 1
    return float((k + 1) * frames_per_point)


# ------------------------------------------------------------------ jobs (run in worker processes)
def _batched_adaptivity(algo: str, policy: Path, phase: int, seed: int) -> list[float]:
    import torch

    from planner.baselines.meta import _data, _inner_step, load_policy
    from planner.baselines.nets import rollout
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
    from planner.baselines.sb3 import SwarmTaskWrapper, _callback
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


def _replan_adaptivity(planner, phase: int) -> list[float]:
    """A planner that adapts by planning again (pomo): each frame of the 4 -> 5 -> 3 phases is
    its plan for that swarm, so every frame of a phase returns the same J."""
    from sim.config import Scenario

    sc = Scenario()
    out: list[float] = []
    for n_uav in CHANGES:
        out += [_one_return(planner, sc, n_uav)] * phase
    return out


def _evaluate(planner, sc) -> dict[str, dict[str, float]]:
    from planner.experiments.evaluate import evaluate_planner

    return {str(n): evaluate_planner(planner, sc, n) for n in SIZES}


def learner_job(algo: str, seed: int, scale: str) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    from planner.base import Planner
    from planner.baselines.learned import MetaPlanner, SharedPlanner
    from sim.config import Scenario

    sc = Scenario()
    S = SCALES[scale]
    t0 = time.perf_counter()
    res: dict[str, Any] = {"algo": algo, "seed": seed}
    with tempfile.TemporaryDirectory() as tmp:
        if algo in ("meta", "shared"):
            from planner.baselines.meta import train_batched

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
        elif algo == "pomo":
            from planner.pomo.planner import PomoPlanner
            from planner.pomo.train import train_pomo

            pcfg = dataclasses.replace(S["pomo"], seed=seed)
            tr = train_pomo(sc, pcfg, out=tmp)
            curve = [h["charts/return"] for h in tr.history]
            res["episodes_to_converge"] = episodes_to_converge(
                curve, pcfg.instances * pcfg.rollouts
            )
            res["updates_to_converge"] = episodes_to_converge(curve, 1)
            res["train_curve"] = curve
            res["train_samples"], res["train_wall_s"] = tr.samples, tr.wall_s
            planner = PomoPlanner(sc, policy_path=tr.policy_file, seed=seed)
            res["eval"] = _evaluate(planner, sc)
            res["adapt_curve"] = _replan_adaptivity(planner, S["phase_episodes"])
        else:
            from planner.baselines.learned import SB3Planner
            from planner.baselines.sb3 import train_sb3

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
    from planner.experiments.evaluate import evaluate_planner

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


def fixed_job(algo: str, scale: str) -> dict[str, Any]:
    from planner.base import SwarmState, get_planner
    from sim.config import Scenario

    sc = Scenario()
    t0 = time.perf_counter()
    kw = {"time_limit_s": SCALES[scale]["exact_time_limit_s"]} if algo == "exact" else {}
    res: dict[str, Any] = {"algo": algo, "eval": {}, "proof": {}}
    for n in SIZES:
        from planner.experiments.evaluate import evaluate_planner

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
