"""``meta`` (MAML with an actor-critic inner loop) and ``shared`` (plain actor-critic across
swarm sizes) trained on the batched :class:`~sim.core.SwarmBatch`.

MAML (Finn, Abbeel & Levine, ICML 2017, Algorithm 3 for RL) with the paper's Algorithm 1 as the
inner learner: a task is one swarm size U in ``[min_uavs, max_uavs]``, one layout of strategic
cells and their demands. Each outer iteration draws ``tasks_per_batch`` tasks; for each task,
``adapt_steps`` (K) inner updates ``theta'_i = theta'_i - inner_lr * grad L_AC`` are taken, each on a
fresh frame of ``envs_per_task`` envs flown with the current fast weights; a last frame flown
with the adapted weights gives the outer loss, whose gradient w.r.t. theta (second order by
default, first order with ``first_order``) updates theta with Adam. All tasks run in one
SwarmBatch (env ``b`` belongs to task ``b // envs_per_task``) and every per-task computation is
``torch.func.vmap``-ed; gradients are taken with ``torch.func.grad`` over
``torch.func.functional_call``.

``shared`` uses the same tasks, network and loss, but one Adam update of theta per frame and no
adaptation: the zero-shot rival of meta-RL.

Departures from the paper: Algorithm 1's ``epsilon``-greedy choice and replay memory are
replaced by on-policy sampling (an actor-critic is on-policy); the Monte-Carlo return of the
frame is the critic's target; the outer learning rate defaults to 1e-3 and is 3e-3 in the experiment and the
shipped policy (Table I's 1e-4 trains far slower in our runs); illegal moves are masked.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from planner.baselines.nets import ActorCritic, Rollout, ac_loss, rollout, value_loss
from planner.configs import MetaConfig
from planner.runs import RunDir
from planner.train_result import TrainResult
from sim.config import Scenario
from sim.core import SwarmBatch
from sim.model import SystemModel

__all__ = [
    "MetaConfig",
    "TrainResult",
    "train_batched",
    "sample_tasks",
    "adapt",
    "load_policy",
    "save_policy",
]

log = logging.getLogger(__name__)


def sample_tasks(
    rng: np.random.Generator, model: SystemModel, n: int, cfg: MetaConfig
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` tasks: swarm sizes ``(n,)`` and per-cell demands ``(n, n_cells)``."""
    n_active = rng.integers(cfg.min_uavs, cfg.max_uavs + 1, size=n)
    demand = np.zeros((n, model.n_cells), dtype=np.int64)
    k = max(len(model.strategic_cells), 1)
    for i in range(n):
        if rng.random() < cfg.paper_layout_prob:
            demand[i] = model.demand
        else:
            cells = rng.choice(model.n_cells, size=k, replace=False)
            demand[i, cells] = rng.integers(1, cfg.max_demand + 1, size=k)
    return n_active, demand


def _loss_fn(net: ActorCritic, cfg: MetaConfig) -> Callable[..., torch.Tensor]:
    def loss(params, obs, mask, actions, returns, alive):
        return ac_loss(
            net,
            params,
            obs,
            mask,
            actions,
            returns,
            alive,
            value_coef=cfg.value_coef,
            entropy_coef=cfg.entropy_coef,
        )

    return loss


def _data(r: Rollout) -> tuple[torch.Tensor, ...]:
    return r.obs, r.mask, r.actions, r.returns, r.alive


def _inner_step(net, cfg, params, batched: bool, data, *, create_graph: bool):
    """One vmapped inner update of every task's fast weights."""
    g = torch.func.vmap(
        torch.func.grad(_loss_fn(net, cfg)), in_dims=(0 if batched else None, 0, 0, 0, 0, 0)
    )(params, *data)
    if not create_graph:
        g = {k: v.detach() for k, v in g.items()}
    return {k: params[k] - cfg.inner_lr * g[k] for k in params}


def adapt(
    net: ActorCritic,
    params: dict[str, torch.Tensor],
    core: SwarmBatch,
    *,
    n_tasks: int,
    steps: int,
    cfg: MetaConfig,
    gamma: float,
    generator: torch.Generator,
    reset: Callable[[], None],
) -> tuple[dict[str, torch.Tensor], list[Rollout]]:
    """K inner updates per task, each on a fresh frame; returns the per-task fast weights
    (leading dim ``n_tasks``) and the rollouts they were computed from."""
    fast: dict[str, torch.Tensor] = {k: v.detach() for k, v in params.items()}
    batched = False
    rolls = []
    for _ in range(steps):
        reset()
        r = rollout(
            core,
            net,
            fast,
            n_tasks=n_tasks,
            gamma=gamma,
            batched=batched,
            generator=generator,
            gae_lambda=cfg.gae_lambda,
        )
        rolls.append(r)
        with torch.no_grad():
            fast = _inner_step(net, cfg, fast, batched, _data(r), create_graph=False)
        batched = True
    if not batched:
        fast = {k: v.unsqueeze(0).expand(n_tasks, *v.shape).clone() for k, v in fast.items()}
    return fast, rolls


def save_policy(
    path: Path,
    net: ActorCritic,
    params: dict[str, torch.Tensor],
    *,
    algo: str,
    cfg: MetaConfig,
    scenario: Scenario,
) -> None:
    torch.save(
        {
            "algo": algo,
            "format": "swarmplan-actor-critic-1",
            "grid": [scenario.grid.rows, scenario.grid.cols],
            "hidden": net.hidden,
            # float16 halves the shipped files; load_state_dict casts back to float32
            "state_dict": {k: v.detach().to(torch.float16) for k, v in params.items()},
            "config": dataclasses.asdict(cfg),
            "gamma": cfg.gamma,
        },
        path,
    )


def load_policy(path: str | Path) -> tuple[ActorCritic, dict[str, torch.Tensor], dict[str, Any]]:
    blob = torch.load(path, map_location="cpu", weights_only=True)
    rows, cols = blob["grid"]
    net = ActorCritic(rows, cols, blob["hidden"])
    net.load_state_dict(blob["state_dict"])
    params = {k: v.detach() for k, v in net.named_parameters()}
    return net, params, blob


def train_batched(
    scenario: Scenario,
    cfg: MetaConfig,
    *,
    algo: str = "meta",
    out: str | Path,
    resume: bool = False,
    progress: bool = False,
    init: dict[str, torch.Tensor] | None = None,
) -> TrainResult:
    """Train ``meta`` or ``shared`` on ``scenario``; writes the run directory under ``out``."""
    if algo not in ("meta", "shared"):
        raise ValueError(f"algo must be meta or shared, got {algo!r}")
    torch.set_num_threads(cfg.threads)
    if cfg.max_uavs > scenario.uav.max_count:
        log.warning(
            "max_uavs %d > the scenario's uav.max_count %d: clamped",
            cfg.max_uavs,
            scenario.uav.max_count,
        )
        top = scenario.uav.max_count
        cfg = dataclasses.replace(cfg, max_uavs=top, min_uavs=min(cfg.min_uavs, top))
    run = RunDir(out, scenario=scenario.name, algo=algo, seed=cfg.seed, resume=resume)
    model = SystemModel.from_scenario(scenario)
    gamma = cfg.gamma
    n_tasks, E = cfg.tasks_per_batch, cfg.envs_per_task
    core = SwarmBatch(model, n_tasks * E, n_slots=cfg.max_uavs)
    torch.manual_seed(cfg.seed)
    net = ActorCritic(model.rows, model.cols, cfg.hidden)
    if init is not None:
        net.load_state_dict(init)
    params = {k: v.detach().clone().requires_grad_(True) for k, v in net.named_parameters()}
    opt = torch.optim.Adam(list(params.values()), lr=cfg.outer_lr)
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    start, samples, wall0 = 0, 0, 0.0
    if run.resumed:
        ck = torch.load(run.checkpoint, map_location="cpu", weights_only=False)
        with torch.no_grad():
            for k in params:
                params[k].copy_(ck["params"][k])
        opt.load_state_dict(ck["opt"])
        rng.bit_generator.state = ck["rng"]
        gen.set_state(ck["gen"])
        start, samples, wall0 = ck["iteration"], ck["samples"], ck["wall_s"]
    loss_fn = _loss_fn(net, cfg)
    history: list[dict[str, float]] = []
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.episodes, initial=start, desc=run.name, unit="ep")

    def checkpoint(it: int) -> None:
        torch.save(
            {
                "params": {k: v.detach() for k, v in params.items()},
                "opt": opt.state_dict(),
                "rng": rng.bit_generator.state,
                "gen": gen.get_state(),
                "iteration": it,
                "samples": samples,
                "wall_s": wall0 + time.perf_counter() - t0,
                "config": dataclasses.asdict(cfg),
            },
            run.checkpoint,
        )
        save_policy(run.policy, net, params, algo=algo, cfg=cfg, scenario=scenario)

    for it in range(start, cfg.episodes):
        if cfg.samples > 0 and samples >= cfg.samples:
            log.info("%s: sample budget of %d reached after %d iterations", algo, cfg.samples, it)
            break
        n_active, demand = sample_tasks(rng, model, n_tasks, cfg)

        def reset(n_active=n_active, demand=demand) -> None:
            core.reset(n_active=np.repeat(n_active, E), demand=np.repeat(demand, E, axis=0))

        if algo == "shared":
            reset()
            r = rollout(
                core,
                net,
                params,
                n_tasks=n_tasks,
                gamma=gamma,
                batched=False,
                generator=gen,
                gae_lambda=cfg.gae_lambda,
            )
            loss = torch.func.vmap(loss_fn, in_dims=(None, 0, 0, 0, 0, 0))(params, *_data(r)).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            samples += r.n_samples
            with torch.no_grad():
                vl = torch.func.vmap(lambda o, g, al: value_loss(net, params, o, g, al))(
                    r.obs, r.returns, r.alive
                ).mean()
            row = {
                "charts/episode_return": float(r.episode_return.mean()),
                "losses/loss": float(loss.detach()),
                "losses/value_loss": float(vl),
            }
            sat = r.metrics["demand_satisfaction"].mean()
        else:
            fast, supports = adapt(
                net,
                params,
                core,
                n_tasks=n_tasks,
                steps=cfg.adapt_steps,
                cfg=cfg,
                gamma=gamma,
                generator=gen,
                reset=reset,
            )
            reset()
            query = rollout(
                core,
                net,
                fast,
                n_tasks=n_tasks,
                gamma=gamma,
                batched=True,
                generator=gen,
                gae_lambda=cfg.gae_lambda,
            )
            samples += query.n_samples + sum(s.n_samples for s in supports)

            def meta_loss(theta, supports=supports, query=query):
                p, batched = theta, False
                for s in supports:
                    p = _inner_step(
                        net, cfg, p, batched, _data(s), create_graph=not cfg.first_order
                    )
                    batched = True
                return torch.func.vmap(loss_fn)(p, *_data(query)).mean()

            theta = {k: v.detach() for k, v in params.items()}
            loss, grads = torch.func.grad_and_value(meta_loss)(theta)[::-1]
            opt.zero_grad()
            for k, v in params.items():
                v.grad = grads[k]
            opt.step()
            with torch.no_grad():
                vl = torch.func.vmap(lambda p, o, g, al: value_loss(net, p, o, g, al))(
                    fast, query.obs, query.returns, query.alive
                ).mean()
            row = {
                "losses/value_loss": float(vl),
                "charts/episode_return": float(query.episode_return.mean()),
                "charts/pre_adapt_return": float(supports[0].episode_return.mean())
                if supports
                else float("nan"),
                "losses/loss": float(loss),
            }
            sat = query.metrics["demand_satisfaction"].mean()
        elapsed = time.perf_counter() - t0
        row.update(
            {
                "charts/demand_satisfaction": float(sat),
                "charts/samples": float(samples),
                "charts/samples_per_s": samples / max(wall0 + elapsed, 1e-9),
            }
        )
        history.append(row)
        run.log(it + 1, row)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(ret=f"{row['charts/episode_return']:.2f}", sat=f"{sat:.2f}")
        if (it + 1) % cfg.checkpoint_every == 0:
            checkpoint(it + 1)
    checkpoint(start + len(history))  # cfg.episodes unless the sample budget ended the run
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
