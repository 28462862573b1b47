"""Gymnasium and PettingZoo environments of the paper's strategic-coverage MDP.

``swarmplan/StrategicCoverage-v0`` (Gymnasium, registered when :mod:`sim` is imported)
=====================================================================================

One policy flies the whole swarm, one UAV per ``step``: within a time slot the active UAVs act
in index order (the order in which :mod:`sim.core` resolves collisions), and the slot closes
after the last one. The observation is always the acting UAV's own view, so one shared
policy serves any swarm size.

+----------------------+-------------------------------------------------------------------+
| Action space         | ``Discrete(5)``: 0 hover, 1 north, 2 south, 3 east, 4 west        |
+----------------------+-------------------------------------------------------------------+
| Observation space    | ``Box(0, 1, (7, rows, cols), float32)``                           |
+----------------------+-------------------------------------------------------------------+
| Reward               | the acting UAV's reward (below); the step that closes the frame   |
|                      | also carries the swarm's end-of-frame unmet-demand penalty        |
+----------------------+-------------------------------------------------------------------+
| Episode              | one time frame T of M slots (``mission.slots``)                   |
+----------------------+-------------------------------------------------------------------+

Observation (channel, meaning, bounds):

=====  ================  ===========================================================
index  channel           meaning
=====  ================  ===========================================================
0      own_position      1 in the acting UAV's cell
1      other_uavs        1 in each cell held by another active UAV
2      remaining_demand  unmet demand phi(t) / max demand of the frame, in [0, 1]
3      strategic         1 in each strategic cell
4      visited           1 in each cell visited this frame
5      time_left         min(1 - D_tot/T_max, 1 - m/M), the same in every cell
6      energy_left       battery share left, the same in every cell
=====  ================  ===========================================================

Reward of a move (Algorithm 1, lines 10-16; weights in ``scenario.reward``)::

    r = w_valid [legal] - w_penalty [off grid, collision, eq. 6/7/11 violated]
        - w_energy * eps / eps_ref + w_strategic * R_Omega [served] + w_coverage [new cell]

Termination: every strategic demand met and every cell visited, no UAV left, or no UAV can
still move within T_max. Truncation: the M slots of the frame are over.

Arguments: ``scenario`` (a :class:`~sim.config.Scenario`, a mapping, or a YAML/JSON path;
default the paper's), ``n_uav`` (UAVs at the start, default ``scenario.uav.count``),
``render_mode`` (``None``, ``"ansi"`` or ``"rgb_array"``: an ``(rows*16, cols*16, 3)`` uint8
image, UAVs red, strategic cells with unmet demand amber, served ones green, visited cells grey).

Action masking: :meth:`StrategicCoverageEnv.action_masks` (sb3-contrib's ``MaskablePPO``
protocol) and ``info["action_mask"]`` give the acting UAV's legal moves ``(5,)``; both already
account for the moves that lower-index UAVs made earlier in the slot (the core resolves them
one by one). Hover is always legal.

Version history: v0 — first release; ``action_masks()`` and ``rgb_array`` added without a
change of dynamics.

PettingZoo: :func:`parallel_env` gives the same MDP with one agent per UAV (``uav_0`` ...),
all acting at once; agents that leave the swarm terminate, agents that join appear.
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from sim.config import Scenario, load_scenario, parse_scenario
from sim.core import N_OBS_CHANNELS, SwarmBatch
from sim.grid import N_ACTIONS
from sim.model import SystemModel

__all__ = ["StrategicCoverageEnv", "SwarmParallelEnv", "parallel_env", "resolve_scenario", "ENV_ID"]

ENV_ID = "swarmplan/StrategicCoverage-v0"


def resolve_scenario(
    scenario: Scenario | dict | str | Path | None, n_uav: int | None = None
) -> Scenario:
    """A :class:`Scenario` from an object, a mapping or a file path, with ``n_uav`` UAVs."""
    if scenario is None or isinstance(scenario, str | Path):
        sc = load_scenario(scenario)
    elif isinstance(scenario, dict):
        sc = parse_scenario(scenario)
    else:
        sc = scenario
    if n_uav is not None and n_uav != sc.uav.count:
        sc = sc.with_uavs(n_uav)
    return sc


def _render_ansi(batch: SwarmBatch, b: int = 0) -> str:
    m = batch.model
    lines = []
    for r in range(m.rows):
        row = []
        for c in range(m.cols):
            k = r * m.cols + c
            us = np.flatnonzero(batch.pos[b] == k)
            if len(us):
                row.append(f"U{us[0]}")
            elif batch.strategic[b, k]:
                row.append(f"S{batch.remaining[b, k]}")
            else:
                row.append("##" if batch.covered[b, k] else "..")
        lines.append(" ".join(row))
    return "\n".join(lines) + f"\nslot {batch.slot[b]}/{batch.M}\n"


_PX = 16


def _render_rgb(batch: SwarmBatch, b: int = 0) -> NDArray[np.uint8]:
    """The grid as an image ``(rows * 16, cols * 16, 3)`` uint8 (see the module docstring)."""
    m = batch.model
    col = np.full((m.n_cells, 3), 235, dtype=np.uint8)
    col[batch.covered[b]] = (190, 190, 190)
    col[~(m.cell_rate_ok & m.altitude_ok)] = (60, 60, 60)
    strat = batch.strategic[b]
    col[strat & (batch.remaining[b] > 0)] = (245, 170, 30)
    col[strat & (batch.remaining[b] == 0)] = (60, 170, 80)
    p = batch.pos[b][batch.active[b]]
    col[p] = (210, 40, 40)
    img = col.reshape(m.rows, m.cols, 3).repeat(_PX, axis=0).repeat(_PX, axis=1)
    img[::_PX, :, :] = 120  # cell borders
    img[:, ::_PX, :] = 120
    return img


class _SwarmEnvMixin:
    """What both envs share: the scenario, its model, a one-env core, spaces, render, metrics."""

    metadata: dict[str, Any]

    def _setup(
        self,
        scenario: Scenario | dict | str | Path | None,
        n_uav: int | None,
        render_mode: str | None,
    ) -> None:
        self.scenario = resolve_scenario(scenario, n_uav)
        self.model = SystemModel.from_scenario(self.scenario)
        self.core = SwarmBatch(self.model, 1)
        shape = (N_OBS_CHANNELS, self.model.rows, self.model.cols)
        self._obs_space = spaces.Box(0.0, 1.0, shape, dtype=np.float32)
        self._act_space = spaces.Discrete(N_ACTIONS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None")
        self.render_mode = render_mode

    def render(self):
        if self.render_mode == "ansi":
            return _render_ansi(self.core)
        if self.render_mode == "rgb_array":
            return _render_rgb(self.core)
        return None

    def metrics(self) -> dict[str, float]:
        """Frame metrics of the current episode (see :meth:`sim.core.SwarmBatch.metrics`)."""
        return {k: float(v[0]) for k, v in self.core.metrics().items()}


class StrategicCoverageEnv(_SwarmEnvMixin, gym.Env):
    """The strategic-coverage MDP as a single-agent Gymnasium env (see the module docstring)."""

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(
        self,
        scenario: Scenario | dict | str | Path | None = None,
        n_uav: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        self._setup(scenario, n_uav, render_mode)
        rows, cols = self.model.rows, self.model.cols
        self.observation_space = self._obs_space
        self.action_space = self._act_space
        self._uav = 0
        self._obs = np.empty((1, self.core.U, N_OBS_CHANNELS, rows, cols), dtype=np.float32)

    @property
    def acting_uav(self) -> int:
        """Index of the UAV whose turn it is."""
        return self._uav

    def _first_active(self, start: int) -> int:
        act = np.flatnonzero(self.core.active[0, start:])
        return int(act[0]) + start if len(act) else -1

    def action_masks(self) -> NDArray[np.bool_]:
        """Legal moves of the acting UAV now ``(5,)`` (hover only when no UAV acts)."""
        if self._uav < 0:
            out = np.zeros(N_ACTIONS, dtype=bool)
            out[0] = True
            return out
        return self.core.action_mask()[0, self._uav]

    def _observation(self) -> NDArray[np.float32]:
        u = max(self._uav, 0)
        self.core.observe(self._obs, only_uav=u)
        return self._obs[0, u].copy()

    def _info(self) -> dict[str, Any]:
        c = self.core
        return {
            "uav": self._uav,
            "slot": int(c.slot[0]),
            "n_active": int(c.active[0].sum()),
            "action_mask": self.action_masks(),
        }

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        # the core draws from the env's own np_random so that one seed drives everything
        self.core.rngs[0] = self.np_random
        opts = options or {}
        self.core.reset(n_active=opts.get("n_active"), demand=opts.get("demand"))
        self._uav = self._first_active(0)
        return self._observation(), self._info()

    def step(self, action):
        if self.core.done[0]:
            raise RuntimeError("step() called after the episode ended; call reset()")
        c = self.core
        u = self._uav
        reward = 0.0
        if u >= 0:
            a = np.array([int(action)], dtype=np.int64)
            reward = float(c.move_uav(u, a)[0])
            nxt = self._first_active(u + 1)
        else:
            nxt = -1
        terminated = truncated = False
        if nxt < 0:
            res = c.end_slot()
            reward += float(res.terminal_reward[0].sum())
            terminated, truncated = bool(res.terminated[0]), bool(res.truncated[0])
            nxt = self._first_active(0)
        self._uav = nxt
        if nxt < 0 and not (terminated or truncated):
            terminated = True
        return self._observation(), reward, terminated, truncated, self._info()


class SwarmParallelEnv(_SwarmEnvMixin, ParallelEnv):
    """The strategic-coverage MDP with one PettingZoo agent per UAV, all acting each slot."""

    metadata = {
        "render_modes": ["ansi", "rgb_array"],
        "name": "swarmplan_strategic_coverage_v0",
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: Scenario | dict | str | Path | None = None,
        n_uav: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        self._setup(scenario, n_uav, render_mode)
        self.possible_agents = [f"uav_{i}" for i in range(self.core.U)]
        self.agents: list[str] = []

    @functools.cache  # noqa: B019 - spaces are per env and immutable
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.cache  # noqa: B019
    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act_space

    def _active_agents(self) -> list[str]:
        return [self.possible_agents[u] for u in np.flatnonzero(self.core.active[0])]

    def _observations(self, agents: list[str]) -> dict[str, NDArray[np.float32]]:
        obs = self.core.observe()[0]
        return {a: obs[int(a.split("_")[1])] for a in agents}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        self.core.rngs[0] = np.random.default_rng(seed)
        opts = options or {}
        self.core.reset(n_active=opts.get("n_active"), demand=opts.get("demand"))
        self.agents = self._active_agents()
        return self._observations(self.agents), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]):
        c = self.core
        acting = list(self.agents)
        acts = np.zeros((1, c.U), dtype=np.int64)
        for a, v in actions.items():
            acts[0, int(a.split("_")[1])] = int(v)
        rewards_arr, res = c.step(acts)
        ended = bool(res.terminated[0] or res.truncated[0])
        now = self._active_agents()
        everyone = acting + [a for a in now if a not in acting]
        obs = self._observations(everyone)
        rewards = {a: float(rewards_arr[0, int(a.split("_")[1])]) for a in everyone}
        terms = {a: bool(res.terminated[0]) or a not in now for a in everyone}
        truncs = {a: bool(res.truncated[0]) for a in everyone}
        infos = {a: {"slot": int(c.slot[0])} for a in everyone}
        self.agents = [] if ended else now
        return obs, rewards, terms, truncs, infos

    def state(self) -> NDArray[np.float32]:
        return self.core.observe()[0].max(axis=0)


def parallel_env(**kwargs: Any) -> SwarmParallelEnv:
    """PettingZoo constructor: ``sim.env.parallel_env(scenario=..., n_uav=...)``."""
    return SwarmParallelEnv(**kwargs)
