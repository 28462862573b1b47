"""One entry point for every learner, and the recipe of the shipped policies.

``swarmplan train-shipped`` runs :data:`SHIPPED` (fixed seeds and budgets) and copies each
run's ``policy.pt`` to ``planner/policies/{algo}.pt``.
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
        from planner.pomo_train import train_pomo

        pomo_cfg = _config(algo, cfg, PomoConfig, ns, episodes, seed)
        return train_pomo(scenario, pomo_cfg, out=out, resume=resume, progress=progress)
    if algo in ("meta", "shared"):
        from planner.meta import train_batched

        meta_cfg = _config(algo, cfg, MetaConfig, ns, episodes, seed)
        return train_batched(
            scenario, meta_cfg, algo=algo, out=out, resume=resume, progress=progress
        )
    from planner.sb3 import train_sb3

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


def train_shipped(
    *, out: str | Path | None = None, only: list[str] | None = None, progress: bool = False
) -> dict[str, Path]:
    """Train the shipped policies; returns algo -> written file."""
    from planner.learned import shipped_policy_path

    dest = Path(out) if out is not None else shipped_policy_path("meta").parent
    dest.mkdir(parents=True, exist_ok=True)
    written: dict[str, Path] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for algo, cfg in SHIPPED.items():
            if only and algo not in only:
                continue
            r = train_any(algo, Scenario(), out=tmp, cfg=cfg, progress=progress)
            target = dest / f"{algo}.pt"
            shutil.copyfile(r.policy_file, target)
            log.info("%s: %d samples in %.1f s", algo, r.samples, r.wall_s)
            written[algo] = target
    return written
