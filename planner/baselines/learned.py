"""Learned planners — ``meta``, ``shared``, ``ppo``, ``a2c``, ``dqn`` — served from the policy
files shipped in ``planner/policies/`` (``swarmplan train-shipped`` makes them) or from any
``policy.pt`` a training run wrote (``policy_path=``).

Every learned planner takes, for each UAV in the core's order, its best *legal* move
(:func:`planner.baselines.nets.choose_in_order`), so plans never contain a blocked move. ``meta`` first
adapts its weights to the task (swarm size, strategic cells and demands) with K actor-critic
steps on simulated frames, seeded, and caches the result per task; ``shared`` and the
Stable-Baselines3 baselines are used as trained (zero-shot).
"""

from __future__ import annotations

import logging
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from planner.base import Planner, register_planner
from sim.core import N_OBS_CHANNELS, SwarmBatch
from sim.errors import SwarmplanError

__all__ = ["PolicyError", "shipped_policy_path", "MetaPlanner", "SharedPlanner", "SB3Planner"]

log = logging.getLogger(__name__)


class PolicyError(SwarmplanError):
    """A policy file is missing or does not fit the scenario."""


def shipped_policy_path(algo: str) -> Path:
    return Path(str(resources.files("planner") / "policies" / f"{algo}.pt"))


def _resolve(algo: str, policy_path: str | Path | None) -> Path:
    p = Path(policy_path) if policy_path is not None else shipped_policy_path(algo)
    if not p.exists():
        raise PolicyError(
            f"policy file {p} for planner {algo!r} does not exist; run `swarmplan train-shipped` "
            f"or give policy_path= of a run's policy.pt"
        )
    return p


def _check_grid(algo: str, blob: dict[str, Any], rows: int, cols: int) -> None:
    if list(blob["grid"]) != [rows, cols]:
        raise PolicyError(
            f"the {algo} policy was trained on a {blob['grid'][0]}x{blob['grid'][1]} grid, the scenario has "
            f"{rows}x{cols}; train one with `swarmplan train --algo {algo} --scenario FILE`"
        )


class _TorchPlanner(Planner):
    def _scores(
        self, core: SwarmBatch, obs: torch.Tensor
    ) -> torch.Tensor:  # (B, U, F) -> (B, U, 5)
        raise NotImplementedError

    def actions(self, core: SwarmBatch) -> NDArray[np.int64]:
        from planner.baselines.nets import choose_in_order

        obs = torch.from_numpy(
            core.observe().reshape(core.B, core.U, N_OBS_CHANNELS * core.n_cells)
        )
        with torch.no_grad():
            scores = self._scores(core, obs)
        a, _ = choose_in_order(core, scores, greedy=True)
        return a


@register_planner("shared")
class SharedPlanner(_TorchPlanner):
    """One actor-critic trained across swarm sizes 3..7, used zero-shot.

    :param scenario: the scenario to plan.
    :param policy_path: a ``policy.pt`` (default: the shipped one).
    """

    algo = "shared"

    def __init__(self, scenario, policy_path: str | Path | None = None, **kwargs: Any) -> None:
        super().__init__(scenario)
        from planner.baselines.meta import load_policy

        torch.set_num_threads(1)
        self.net, self.params, self.blob = load_policy(_resolve(self.algo, policy_path))
        _check_grid(self.algo, self.blob, self.model.rows, self.model.cols)

    def _scores(self, core, obs):
        logits, _ = torch.func.functional_call(self.net, self.params, (obs,))
        return logits


@register_planner("meta")
class MetaPlanner(SharedPlanner):
    """MAML actor-critic (Finn et al. 2017; the paper's Algorithm 1) adapted to each task.

    :param adapt_steps: K inner steps before planning (default: the K it was trained with).
    :param adapt_envs: frames flown per adaptation step.
    :param seed: seed of the adaptation rollouts (same seed, same plan).
    """

    algo = "meta"

    def __init__(
        self,
        scenario,
        policy_path: str | Path | None = None,
        adapt_steps: int | None = None,
        adapt_envs: int = 16,
        seed: int = 0,
        **kwargs: Any,
    ) -> None:
        super().__init__(scenario, policy_path)
        from planner.baselines.meta import MetaConfig

        known = {
            k: v for k, v in self.blob["config"].items() if k in MetaConfig.__dataclass_fields__
        }
        self.cfg = MetaConfig(**known)
        self.adapt_steps = self.cfg.adapt_steps if adapt_steps is None else int(adapt_steps)
        self.adapt_envs = adapt_envs
        self.seed = seed
        self._cache: dict[tuple, dict[str, torch.Tensor]] = {}
        self._fast: dict[str, torch.Tensor] = self.params
        self.adapt_s = 0.0

    def adapted(self, n_active: int, demand: NDArray[np.int64]) -> dict[str, torch.Tensor]:
        """Fast weights for one task (cached)."""
        from planner.baselines.meta import adapt

        key = (int(n_active), tuple(int(x) for x in demand))
        if key not in self._cache:
            t0 = time.perf_counter()
            if self.adapt_steps == 0:
                self._cache[key] = self.params
            else:
                n_slots = max(int(n_active), 1)
                core = SwarmBatch(self.model, self.adapt_envs, n_slots=max(n_slots, 1))

                def reset() -> None:
                    core.reset(
                        n_active=int(n_active),
                        demand=np.broadcast_to(demand, (self.adapt_envs, len(demand))),
                    )

                gen = torch.Generator().manual_seed(self.seed)
                fast, _ = adapt(
                    self.net,
                    self.params,
                    core,
                    n_tasks=1,
                    steps=self.adapt_steps,
                    cfg=self.cfg,
                    gamma=self.cfg.gamma,
                    generator=gen,
                    reset=reset,
                )
                self._cache[key] = {k: v[0] for k, v in fast.items()}
            self.adapt_s = time.perf_counter() - t0
            log.info("meta: adapted to %s UAVs in %.1f ms", n_active, 1000 * self.adapt_s)
        return self._cache[key]

    def begin_frame(self, core: SwarmBatch) -> None:
        self._fast = self.adapted(int(core.active[0].sum()), core.demand[0])

    def _scores(self, core, obs):
        logits, _ = torch.func.functional_call(self.net, self._fast, (obs,))
        return logits


class SB3Planner(_TorchPlanner):
    """A Stable-Baselines3 policy (PPO, A2C or DQN) shared by every UAV, used zero-shot."""

    algo = "ppo"

    def __init__(self, scenario, policy_path: str | Path | None = None, **kwargs: Any) -> None:
        super().__init__(scenario)
        from planner.baselines.sb3 import load_sb3_policy

        torch.set_num_threads(1)
        self.policy, self.blob = load_sb3_policy(_resolve(self.algo, policy_path))
        _check_grid(self.algo, self.blob, self.model.rows, self.model.cols)

    def _scores(self, core, obs):
        from planner.baselines.sb3 import sb3_scores

        B, U, F = obs.shape
        o = obs.reshape(B * U, N_OBS_CHANNELS, self.model.rows, self.model.cols)
        return sb3_scores(self.policy, self.algo, o).reshape(B, U, -1)


@register_planner("ppo")
class PPOPlanner(SB3Planner):
    algo = "ppo"


@register_planner("a2c")
class A2CPlanner(SB3Planner):
    algo = "a2c"


@register_planner("dqn")
class DQNPlanner(SB3Planner):
    algo = "dqn"
