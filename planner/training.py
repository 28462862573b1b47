"""One entry point for every learner, and the recipe of the shipped policies.

``swarmplan train-shipped`` runs :data:`SHIPPED` (fixed seeds and budgets) and copies each
run's ``policy.pt`` to ``planner/policies/{algo}.pt``. With ``workers`` > 1 the learners train
side by side, one process each (one torch thread each: every learner's config fixes its
threads, so a run's numbers do not depend on the workers), the longest first
(:data:`SHIPPED_WALL_S`, the wall times measured on the 2-core machine): on 2 cores the six take
about as long as pomo plus DQN instead of their sum.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import shutil
import tempfile
from pathlib import Path
from typing import TypeVar

from planner.configs import MetaConfig, PomoConfig, SB3Config, config_from_args
from planner.train_result import TrainResult
from sim.config import Scenario

_C = TypeVar("_C", MetaConfig, SB3Config, PomoConfig)

__all__ = ["train_any", "train_shipped", "SHIPPED"]

log = logging.getLogger(__name__)

#: algo -> config of the shipped policy (paper scenario); wall time on 2 cores in docs/results.md
SHIPPED: dict[str, MetaConfig | SB3Config | PomoConfig] = {
    "meta": MetaConfig(
        seed=0, episodes=400, tasks_per_batch=16, envs_per_task=4, adapt_steps=1, outer_lr=3e-3
    ),
    "shared": MetaConfig(seed=0, episodes=1000, tasks_per_batch=16, envs_per_task=4),
    "ppo": SB3Config(seed=0, episodes=10**6, samples=1_000_000),
    "a2c": SB3Config(seed=0, episodes=10**6, samples=1_000_000),
    "dqn": SB3Config(seed=0, episodes=10**6, samples=1_000_000),
    # generated layouts 4x4..12x12 (sim.generator training seeds) and the paper's scenario
    "pomo": PomoConfig(seed=0, episodes=600),
}

#: wall time (s) of each shipped run as last measured alone on the loaded 2-core machine
#: (docs/results.md); only the order of a parallel train-shipped uses it (longest first)
SHIPPED_WALL_S: dict[str, float] = {
    "pomo": 1823.0,
    "ppo": 1232.0,
    "a2c": 1059.0,
    "dqn": 934.0,
    "meta": 234.0,
    "shared": 202.0,
}


def train_any(
    algo: str,
    scenario: Scenario,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    out: str | Path,
    resume: bool = False,
    progress: bool = False,
    args: argparse.Namespace | None = None,
    cfg: MetaConfig | SB3Config | PomoConfig | None = None,
) -> TrainResult:
    """Train ``algo`` (its run directory under ``out``); the result holds no learner object.

    ``cfg`` (default: from ``args``, ``episodes`` and ``seed``) must be the algo's config type.
    """
    ns = args or argparse.Namespace()
    if algo == "pomo":
        from planner.pomo.train import train_pomo

        pomo_cfg = _config(algo, cfg, PomoConfig, ns, episodes, seed)
        return train_pomo(scenario, pomo_cfg, out=out, resume=resume, progress=progress)
    if algo in ("meta", "shared"):
        from planner.baselines.meta import train_batched

        meta_cfg = _config(algo, cfg, MetaConfig, ns, episodes, seed)
        return train_batched(
            scenario, meta_cfg, algo=algo, out=out, resume=resume, progress=progress
        )
    from planner.baselines.sb3 import train_sb3

    sb3_cfg = _config(algo, cfg, SB3Config, ns, episodes, seed)
    r = train_sb3(scenario, sb3_cfg, algo=algo, out=out, resume=resume, progress=progress)
    return dataclasses.replace(r, model=None)


def _config(
    algo: str,
    cfg: MetaConfig | SB3Config | PomoConfig | None,
    kind: type[_C],
    args: argparse.Namespace,
    episodes: int | None,
    seed: int | None,
) -> _C:
    if cfg is None:
        return config_from_args(kind, args, episodes=episodes, seed=seed)
    if not isinstance(cfg, kind):
        raise TypeError(f"cfg: {algo} trains with a {kind.__name__}, got {type(cfg).__name__}")
    return cfg


def _train_one(
    algo: str, cfg: MetaConfig | SB3Config | PomoConfig, tmp: str, progress: bool
) -> tuple[str, str, int, float]:
    """One shipped run (a worker process's job): ``(algo, policy file, samples, wall_s)``."""
    r = train_any(algo, Scenario(), out=tmp, cfg=cfg, progress=progress)
    return algo, str(r.policy_file), r.samples, r.wall_s


def train_shipped(
    *,
    out: str | Path | None = None,
    only: list[str] | None = None,
    progress: bool = False,
    workers: int = 1,
) -> dict[str, Path]:
    """Train the shipped policies (``workers`` processes side by side; 1: one after the
    other in this process); returns algo -> written file. A policy file is replaced only once
    its run has finished."""
    from planner.baselines.learned import shipped_policy_path

    if workers < 1:
        raise ValueError(f"workers: {workers} must be >= 1")
    dest = Path(out) if out is not None else shipped_policy_path("meta").parent
    dest.mkdir(parents=True, exist_ok=True)
    algos = [a for a in SHIPPED if not only or a in only]
    algos.sort(key=lambda a: -SHIPPED_WALL_S.get(a, 0.0))
    written: dict[str, Path] = {}

    def keep(algo: str, policy: str, samples: int, wall_s: float) -> None:
        target = dest / f"{algo}.pt"
        shutil.copyfile(policy, target)
        log.info("%s: %d samples in %.1f s", algo, samples, wall_s)
        written[algo] = target

    with tempfile.TemporaryDirectory() as tmp:
        if workers == 1 or len(algos) <= 1:
            for algo in algos:
                keep(*_train_one(algo, SHIPPED[algo], tmp, progress))
        else:
            import concurrent.futures as cf
            import multiprocessing as mp

            ctx = mp.get_context("spawn")  # torch and numba are not fork-safe
            with cf.ProcessPoolExecutor(min(workers, len(algos)), mp_context=ctx) as ex:
                futures = [ex.submit(_train_one, a, SHIPPED[a], tmp, False) for a in algos]
                for fut in cf.as_completed(futures):
                    keep(*fut.result())
    return {a: written[a] for a in SHIPPED if a in written}
