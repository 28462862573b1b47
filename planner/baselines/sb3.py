"""``ppo``, ``a2c``, ``dqn``: Stable-Baselines3 baselines on ``swarmplan/StrategicCoverage-v0``.

One policy is shared by all UAVs: the Gymnasium env steps one UAV at a time and always shows
the acting UAV's own observation, so the action space is ``Discrete(5)`` for any swarm size
(DQN included — never a joint action space of 5^U). :class:`SwarmTaskWrapper` draws the swarm
size of each episode (the same 3..7 as the batched learners, on the scenario's layout) or
follows a schedule, and records each episode; the rewards are the env's, the same return every
learner maximises (docs/objective.md).

Action masks (fair baselines): ``ppo`` is sb3-contrib's ``MaskablePPO``, which samples only the
moves of :meth:`sim.env.StrategicCoverageEnv.action_masks` and trains on the masked
distribution; ``a2c`` and ``dqn`` have no masked variant in SB3, so :class:`LegalMoveWrapper`
applies the mask in the env: an illegal move is flown as a hover (legal, no penalty). Every
learner therefore learns without blocked moves, and at planning time every learned planner
takes its best legal move (:func:`planner.baselines.nets.choose_in_order`).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
import torch

from planner.configs import SB3Config
from planner.runs import RunDir
from planner.train_result import TrainResult
from sim.config import Scenario
from sim.env import StrategicCoverageEnv

if TYPE_CHECKING:
    from stable_baselines3.common.policies import BasePolicy

__all__ = [
    "SB3Config",
    "SwarmTaskWrapper",
    "train_sb3",
    "make_sb3",
    "load_sb3_policy",
    "save_sb3_policy",
    "SB3_ALGOS",
    "LegalMoveWrapper",
]

log = logging.getLogger(__name__)
SB3_ALGOS = ("ppo", "a2c", "dqn")


class SwarmTaskWrapper(gym.Wrapper):
    """Swarm size per episode and an episode log.

    :param env: a :class:`~sim.env.StrategicCoverageEnv`.
    :param rng: generator of the swarm-size draws.
    :param sizes: ``(lo, hi)`` swarm sizes drawn uniformly, or
    :param schedule: ``episode -> n_active`` (overrides ``sizes``).
    """

    def __init__(
        self,
        env: StrategicCoverageEnv,
        *,
        rng: np.random.Generator,
        sizes: tuple[int, int] = (3, 7),
        schedule: Callable[[int], int] | None = None,
    ) -> None:
        super().__init__(env)
        self.rng = rng
        self.sizes = sizes
        self.schedule = schedule
        self.episode = 0
        self.episodes: list[dict[str, float]] = []
        self._ret = 0.0
        self._n = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        n = (
            self.schedule(self.episode)
            if self.schedule
            else int(self.rng.integers(self.sizes[0], self.sizes[1] + 1))
        )
        self._ret = 0.0
        self._n = n
        opts = dict(options or {})
        opts.setdefault("n_active", n)
        return self.env.reset(seed=seed, options=opts)

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        core = self.env.unwrapped.core  # the env's reward already holds the core's early-end bonus
        self._ret += r
        if term or trunc:
            m = core.metrics()
            self.episodes.append(
                {
                    "episode_return": self._ret,
                    "n_uav": self._n,
                    "demand_satisfaction": float(m["demand_satisfaction"][0]),
                    "blocked_moves": float(m["blocked_moves"][0]),
                }
            )
            self.episode += 1
        return obs, r, term, trunc, info


class LegalMoveWrapper(gym.Wrapper):
    """Flies an illegal move (off the grid, into a held or forbidden cell, past T_max) as a hover:
    the action mask applied for learners without a masked variant (A2C, DQN)."""

    def step(self, action):
        mask = self.action_masks()
        a = int(action)
        if not mask[a]:
            a = 0
        return self.env.step(a)

    def action_masks(self) -> np.ndarray:
        base = self.env.unwrapped
        assert isinstance(base, StrategicCoverageEnv), type(base)
        return base.action_masks()


def _algo_cls(algo: str):
    import stable_baselines3 as sb3
    from sb3_contrib import MaskablePPO

    return {"ppo": MaskablePPO, "a2c": sb3.A2C, "dqn": sb3.DQN}[algo]


def make_sb3(algo: str, env: gym.Env, cfg: SB3Config):
    """A fresh SB3 learner with this project's hyperparameters."""
    cls = _algo_cls(algo)
    if algo != "ppo":
        env = LegalMoveWrapper(env)
    kw: dict[str, Any] = {
        "policy": "MlpPolicy",
        "env": env,
        "gamma": cfg.gamma,
        "seed": cfg.seed,
        "device": "cpu",
        "verbose": 0,
        "learning_rate": cfg.learning_rate,
        "policy_kwargs": {"net_arch": [cfg.hidden, cfg.hidden]},
    }
    if algo == "ppo":
        kw.update(n_steps=512, batch_size=128, n_epochs=4, ent_coef=0.01, learning_rate=3e-4)
    elif algo == "a2c":
        kw.update(n_steps=16, ent_coef=0.01)
    else:
        kw.update(
            buffer_size=50_000,
            learning_starts=500,
            train_freq=4,
            target_update_interval=1000,
            exploration_fraction=0.3,
            exploration_final_eps=0.05,
            batch_size=64,
        )
    return cls(**kw)


def _callback(
    run: RunDir | None,
    wrapper: SwarmTaskWrapper,
    stop_after: int,
    bar,
    every: int,
    save: Callable[[], None],
    max_samples: int = 0,
):
    from stable_baselines3.common.callbacks import BaseCallback

    class _CB(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.logged = len(wrapper.episodes)
            self.losses: dict[str, float] = {}
            self.t0 = time.perf_counter()

        def _grab_losses(self) -> None:
            nv = self.model.logger.name_to_value
            for k in (
                "train/loss",
                "train/value_loss",
                "train/policy_loss",
                "train/explained_variance",
            ):
                if k in nv:
                    self.losses["losses/" + k.split("/")[1]] = float(nv[k])

        def _on_rollout_start(self) -> None:
            self._grab_losses()

        def _on_step(self) -> bool:
            self._grab_losses()
            while self.logged < len(wrapper.episodes):
                ep = wrapper.episodes[self.logged]
                self.logged += 1
                row = {
                    "charts/episode_return": ep["episode_return"],
                    "charts/demand_satisfaction": ep["demand_satisfaction"],
                    "charts/n_uav": ep["n_uav"],
                    "charts/samples": float(self.num_timesteps),
                    "charts/samples_per_s": self.num_timesteps
                    / max(time.perf_counter() - self.t0, 1e-9),
                    **self.losses,
                }
                ep.update(row)
                if run is not None:
                    run.log(self.logged, row)
                if bar is not None:
                    bar.update(1)
                if every and self.logged % every == 0:
                    save()
            if max_samples and self.num_timesteps >= max_samples:
                return False
            return self.logged < stop_after

    return _CB()


def save_sb3_policy(path: Path, model, *, algo: str, cfg: SB3Config, scenario: Scenario) -> None:
    sd = model.policy.state_dict()
    if algo == "dqn":  # the target network is only needed for training
        sd = {k: v for k, v in sd.items() if not k.startswith("q_net_target")}
    sd = {
        k: (v.to(torch.float16) if v.is_floating_point() else v) for k, v in sd.items()
    }  # half the size
    torch.save(
        {
            "algo": algo,
            "format": "swarmplan-sb3-1",
            "masked": True,
            "grid": [scenario.grid.rows, scenario.grid.cols],
            "hidden": cfg.hidden,
            "state_dict": sd,
            "config": dataclasses.asdict(cfg),
        },
        path,
    )


def load_sb3_policy(path: str | Path):
    """The SB3 policy module of a saved file, and the file's metadata."""
    from gymnasium import spaces

    from sim.core import N_OBS_CHANNELS

    blob = torch.load(path, map_location="cpu", weights_only=True)
    rows, cols = blob["grid"]
    obs_space = spaces.Box(0.0, 1.0, (N_OBS_CHANNELS, rows, cols), dtype=np.float32)
    act_space = spaces.Discrete(5)
    net_arch = [blob["hidden"], blob["hidden"]]
    pol: BasePolicy
    if blob["algo"] == "dqn":
        from stable_baselines3.dqn.policies import DQNPolicy

        pol = DQNPolicy(obs_space, act_space, lambda _: 0.0, net_arch=net_arch)
        pol.load_state_dict(blob["state_dict"], strict=False)
    else:
        from stable_baselines3.common.policies import ActorCriticPolicy

        pol = ActorCriticPolicy(obs_space, act_space, lambda _: 0.0, net_arch=net_arch)
        pol.load_state_dict(blob["state_dict"])
    pol.set_training_mode(False)
    return pol, blob


def sb3_scores(pol, algo: str, obs: torch.Tensor) -> torch.Tensor:
    """Action scores ``(N, 5)`` (logits or Q-values) of observations ``(N, 7, rows, cols)``."""
    with torch.no_grad():
        if algo == "dqn":
            return pol.q_net(obs)
        return pol.get_distribution(obs).distribution.logits


def train_sb3(
    scenario: Scenario,
    cfg: SB3Config,
    *,
    algo: str,
    out: str | Path | None,
    resume: bool = False,
    progress: bool = False,
    schedule: Callable[[int], int] | None = None,
    init_policy: dict[str, torch.Tensor] | None = None,
) -> TrainResult:
    """Train one SB3 baseline for ``cfg.episodes`` episodes; ``out=None`` writes no run dir."""
    if algo not in SB3_ALGOS:
        raise ValueError(f"algo must be one of {SB3_ALGOS}")
    torch.set_num_threads(cfg.threads)
    if cfg.max_uavs > scenario.uav.max_count:
        top = scenario.uav.max_count
        log.warning("max_uavs %d > the scenario's uav.max_count %d: clamped", cfg.max_uavs, top)
        cfg = dataclasses.replace(cfg, max_uavs=top, min_uavs=min(cfg.min_uavs, top))
    run = (
        RunDir(out, scenario=scenario.name, algo=algo, seed=cfg.seed, resume=resume)
        if out is not None
        else None
    )
    rng = np.random.default_rng(cfg.seed)
    wrapper = SwarmTaskWrapper(
        StrategicCoverageEnv(scenario),
        rng=rng,
        sizes=(cfg.min_uavs, cfg.max_uavs),
        schedule=schedule,
    )
    ck = run.path / "checkpoint.zip" if run is not None else None
    done = 0
    if run is not None and run.resumed and ck is not None and ck.exists():
        env = wrapper if algo == "ppo" else LegalMoveWrapper(wrapper)
        model = _algo_cls(algo).load(ck, env=env, device="cpu")
        done = len(run.read_metrics())
        wrapper.episode = done
        wrapper.episodes = [{} for _ in range(done)]
    else:
        model = make_sb3(algo, wrapper, cfg)
        if init_policy is not None:
            model.policy.load_state_dict(init_policy, strict=False)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.episodes, initial=done, desc=run.name if run else algo, unit="ep")

    def save() -> None:
        if run is not None:
            model.save(ck)
            save_sb3_policy(run.policy, model, algo=algo, cfg=cfg, scenario=scenario)

    stop = cfg.episodes if not cfg.samples else 10**9
    cb = _callback(run, wrapper, stop, bar, cfg.checkpoint_every, save, max_samples=cfg.samples)
    t0 = time.perf_counter()
    if done < cfg.episodes or (cfg.samples and model.num_timesteps < cfg.samples):
        # the callback stops at cfg.episodes; total_timesteps (an upper bound on the frames'
        # steps) only sets the schedules, e.g. DQN's exploration decays over its first 30 %
        total = cfg.samples or cfg.episodes * scenario.mission.slots * cfg.max_uavs
        model.learn(
            total_timesteps=total, callback=cb, reset_num_timesteps=not (run and run.resumed)
        )
    wall = time.perf_counter() - t0
    save()
    if bar is not None:
        bar.close()
    if run is not None:
        run.close()
    hist = [e for e in wrapper.episodes if e]
    return TrainResult(
        run=run.name if run else algo,
        path=run.path if run else None,
        history=hist,
        samples=int(model.num_timesteps),
        wall_s=wall,
        model=model,
    )
