"""Training of the ``pomo`` policy: POMO's shared-baseline REINFORCE over generated instances.

One update draws ``instances`` scenarios; instance i of the run is
``sim.generator.generate_scenario(first_instance_seed + i, side=(min_side, side_now))`` (every
seed passes :func:`sim.generator.check_training_seed`: the evaluation seeds are never trained
on), or, with probability ``paper_prob``, the given scenario (the paper's by default) with U
drawn in 3..7. Each instance is flown ``rollouts`` times in one :class:`~sim.core.SwarmBatch`,
the envs split evenly over the grid's symmetries (:func:`planner.pomo.net.transforms_for`), with
actions sampled from the masked policy. The loss of the instance is

    - sum_{i,t} (G_t^i - mean_j G_t^j) / (std_j J_j + 1) * log pi(a_t^i) / n_decisions
    - entropy_coef * (mean entropy per decision)

with G_t^i the swarm's reward-to-go from slot t of rollout i and J = G_0 the return of
docs/objective.md (no shaping: the shared per-slot baseline alone makes the frame's return a
usable signal; the past rewards a slot cannot change are left out), averaged over the instances of the update; Adam with a
clipped gradient norm and a learning rate decaying linearly from ``lr`` to
``final_lr_frac * lr``. **Curriculum**: the largest grid side grows linearly from
``min_side + 2`` to ``max_side`` over the first ``curriculum_frac`` of the updates.

The run directory (``{scenario}__pomo__{seed}__{time}``) holds ``metrics.csv`` (``charts/return``:
mean J of the sampled rollouts, ``charts/best_return``: mean over instances of the best one,
``charts/demand_satisfaction``, ``charts/side``, ``losses/loss``, ``losses/entropy``),
``checkpoint.pt`` and ``policy.pt``.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

import numpy as np
import torch

from planner.configs import PomoConfig
from planner.pomo.net import CellTables, PomoNet, fly, log_probs, transforms_for, views_of
from planner.pomo.planner import save_pomo
from planner.runs import RunDir
from planner.train_result import TrainResult
from sim.config import Scenario
from sim.core import SwarmBatch
from sim.generator import check_training_seed, generate_scenario
from sim.model import SystemModel

__all__ = ["train_pomo", "side_at", "draw_instance"]

log = logging.getLogger(__name__)


def side_at(cfg: PomoConfig, it: int) -> int:
    """Largest grid side of update ``it`` (the curriculum)."""
    lo = min(cfg.min_side + 2, cfg.max_side)
    span = max(cfg.curriculum_frac * cfg.episodes, 1.0)
    return int(min(cfg.max_side, lo + round(min(it / span, 1.0) * (cfg.max_side - lo))))


def draw_instance(
    rng: np.random.Generator, cfg: PomoConfig, it: int, index: int, base: Scenario
) -> Scenario:
    """Instance ``index`` of the run (module docstring)."""
    seed = check_training_seed(cfg.first_instance_seed + index)
    if rng.random() < cfg.paper_prob:
        return base.with_uavs(int(rng.integers(3, 8)))
    return generate_scenario(seed, side=(cfg.min_side, side_at(cfg, it)))


def _groups(rows: int, cols: int, n: int) -> list[tuple[int, int, int]]:
    views = transforms_for(rows, cols)
    edges = np.linspace(0, n, len(views) + 1).round().astype(int)
    return [
        (int(a), int(b), k) for a, b, k in zip(edges[:-1], edges[1:], views, strict=True) if b > a
    ]


def train_pomo(
    scenario: Scenario,
    cfg: PomoConfig,
    *,
    out: str | Path,
    resume: bool = False,
    progress: bool = False,
) -> TrainResult:
    """Train the pomo policy (the run directory under ``out``).

    :param scenario: the scenario of the ``paper_prob`` share of instances.
    :param cfg: the run's :class:`~planner.configs.PomoConfig`.
    :param out: parent folder of the run directory.
    """
    check_training_seed(cfg.first_instance_seed)
    check_training_seed(cfg.first_instance_seed + cfg.episodes * cfg.instances - 1)
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    net = PomoNet(cfg.channels, cfg.layers, cfg.head_hidden)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    rng = np.random.default_rng(cfg.seed)
    run = RunDir(out, scenario=scenario.name, algo="pomo", seed=cfg.seed, resume=resume)
    start, samples, wall0 = 0, 0, 0.0
    if run.resumed:
        ck = torch.load(run.checkpoint, map_location="cpu", weights_only=False)
        net.load_state_dict(ck["net"])
        opt.load_state_dict(ck["opt"])
        rng.bit_generator.state = ck["rng"]
        start, samples, wall0 = ck["iteration"], ck["samples"], ck["wall_s"]
    t0 = time.perf_counter()
    history: list[dict[str, float]] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.episodes, initial=start, desc=run.name, unit="upd")

    def checkpoint(it: int) -> None:
        torch.save(
            {
                "net": net.state_dict(),
                "opt": opt.state_dict(),
                "rng": rng.bit_generator.state,
                "iteration": it,
                "samples": samples,
                "wall_s": wall0 + time.perf_counter() - t0,
                "config": dataclasses.asdict(cfg),
            },
            run.checkpoint,
        )
        save_pomo(run.policy, net, config=dataclasses.asdict(cfg))

    it = start
    for it in range(start, cfg.episodes):
        if cfg.time_budget_s > 0 and wall0 + time.perf_counter() - t0 > cfg.time_budget_s:
            log.info("pomo: time budget reached after %d updates", it)
            break
        if cfg.samples > 0 and samples >= cfg.samples:
            log.info("pomo: sample budget of %d reached after %d updates", cfg.samples, it)
            break
        frac = it / max(cfg.episodes - 1, 1)
        for group in opt.param_groups:
            group["lr"] = cfg.lr * (1.0 - (1.0 - cfg.final_lr_frac) * frac)
        net.train()
        opt.zero_grad()
        rets, bests, sats, ents, losses = [], [], [], [], []
        for k in range(cfg.instances):
            sc = draw_instance(rng, cfg, it, it * cfg.instances + k, scenario)
            model = SystemModel.from_scenario(sc)
            tables = CellTables(model)
            core = SwarmBatch(model, cfg.rollouts)
            core.reset(seeds=[int(s) for s in rng.integers(0, 2**31, size=cfg.rollouts)])
            views = views_of(_groups(model.rows, model.cols, cfg.rollouts))
            r = fly(net, core, tables, views=views, rng=rng, record=True)
            if not r.record:
                continue
            J = torch.from_numpy(r.returns).float()
            # reward-to-go of the swarm from each slot, less its mean over the instance's
            # rollouts at that slot (POMO's shared baseline, per slot: still unbiased)
            rtg = torch.from_numpy(np.cumsum(r.slot_rewards[::-1], 0)[::-1].copy()).float()
            adv = (rtg - rtg.mean(1, keepdim=True)) / (J.std() + 1.0)
            logp, ent, cnt = log_probs(net, r.record, views)
            n_dec = cnt.sum().clamp_min(1.0)
            ent_mean = ent.sum() / n_dec
            loss = (-(adv * logp).sum() / n_dec - cfg.entropy_coef * ent_mean) / cfg.instances
            loss.backward()
            samples += int(sum(int(m.any(-1).sum()) for *_, m, _a in r.record))
            rets.append(float(J.mean()))
            bests.append(float(J.max()))
            sats.append(float(r.metrics["demand_satisfaction"].mean()))
            ents.append(float(ent_mean.detach()))
            losses.append(float(loss.detach()) * cfg.instances)
        torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.grad_clip)
        opt.step()
        row = {
            "charts/return": float(np.mean(rets)) if rets else float("nan"),
            "charts/best_return": float(np.mean(bests)) if bests else float("nan"),
            "charts/demand_satisfaction": float(np.mean(sats)) if sats else float("nan"),
            "charts/side": float(side_at(cfg, it)),
            "charts/samples": float(samples),
            "losses/loss": float(np.mean(losses)) if losses else float("nan"),
            "losses/entropy": float(np.mean(ents)) if ents else float("nan"),
        }
        history.append(row)
        run.log(it + 1, row)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                ret=f"{row['charts/return']:.1f}", sat=f"{row['charts/demand_satisfaction']:.2f}"
            )
        if (it + 1) % cfg.checkpoint_every == 0:
            checkpoint(it + 1)
    else:
        it = cfg.episodes
    checkpoint(len(history) + start if it != cfg.episodes else cfg.episodes)
    if bar is not None:
        bar.close()
    run.close()
    return TrainResult(
        run=run.name,
        path=run.path,
        history=history,
        samples=samples,
        wall_s=wall0 + time.perf_counter() - t0,
    )
