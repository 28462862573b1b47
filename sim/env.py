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
|                      | also carries the swarm's end-of-frame terms (below)               |
+----------------------+-------------------------------------------------------------------+
| Episode              | one time frame T of M slots (``mission.slots``): at most          |
|                      | M x ``uav.max_count`` steps (``max_frame_steps``; 192 for the     |
|                      | paper, the registered ``max_episode_steps``)                      |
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

End of the frame (``SlotResult.terminal_reward`` of :meth:`sim.core.SwarmBatch.end_slot`, the
one place both terms are computed -- the planners and the SB3 wrapper read them from there --
added to the reward of the step that closes the last slot; the sum over the active UAVs)::

    - w_unmet * unmet demand                                        (every frame)
    + n_active * (M - m) * (w_valid - w_energy * P_oper hover_s / eps_ref)   (an early end)

The second term pays, when the frame terminates at slot m < M, the legal hovers the UAVs would
have flown in the slots left, so that finishing early never lowers the return: every frame's
return is the fixed-horizon objective of docs/objective.md.

Termination: every strategic demand met and every cell visited, no UAV left, or no UAV can
still move within T_max. Truncation: the M slots of the frame are over.

Seeding (``random_layout``). With ``random_layout=False`` (the class's default: the planners
train and are evaluated on the scenario's own layout) the seed drives only the random joins and
leaves of ``scenario.swarm`` (none in the paper's scenario, whose frames are then the same for
every seed). With ``random_layout=True`` -- what ``gymnasium.make("swarmplan/StrategicCoverage-v0")``
and ``parallel_env(random_layout=True)`` give -- every ``reset`` also draws from the env's
generator, where the scenario leaves it open:

* the device placement, unless ``devices.positions_m`` is given (a new ``scenario.seed``: the
  devices' rates, hence each cell's collection time and the cells eq. 6 forbids), and
* the launch cells, unless ``uav.start_cells`` is given (``uav.max_count`` distinct cells a UAV
  may enter, non-strategic ones when there are enough).

``reset(seed=s)`` gives the same episode for the same ``s`` (observations, rewards, masks,
joins and leaves) and, in the paper's scenario, another one for another ``s``; ``reset()``
without a seed goes on drawing from the generator. :attr:`episode_scenario` is the scenario
of the current episode.

Arguments: ``scenario`` (a :class:`~sim.config.Scenario`, a mapping, or a YAML/JSON path;
default the paper's), ``n_uav`` (UAVs at the start, default ``scenario.uav.count``),
``random_layout`` (above), ``render_mode``:

* ``"ansi"``: ``render()`` returns the grid as text (``U<k>`` a UAV, ``S<d>`` a strategic cell
  with demand d left, ``##`` a visited cell, ``..`` the others) and the slot;
* ``"rgb_array"``: an ``(rows*16, cols*16, 3)`` uint8 image, UAVs red, strategic cells with
  unmet demand amber, served ones green, visited cells grey, forbidden cells dark;
* ``"human"``: the ``"ansi"`` frame printed to stdout after every ``reset`` and ``step`` (and
  by ``render()``, which returns ``None``) -- a terminal view that works headless, with no
  window and no frame-rate wait (``render_fps`` is the rate for video recorders).

The registered ``max_episode_steps`` (192) is the paper's bound: ``TimeLimit`` would cut a
larger scenario's frame short, so give its own, ``gymnasium.make(ENV_ID, scenario=...,
max_episode_steps=StrategicCoverageEnv(scenario).max_frame_steps)``.

Action masking: :meth:`StrategicCoverageEnv.action_masks` (sb3-contrib's ``MaskablePPO``
protocol) and ``info["action_mask"]`` give the acting UAV's legal moves ``(5,)``; both already
account for the moves that lower-index UAVs made earlier in the slot (the core resolves them
one by one). Hover is always legal.

Version history: v0 — first release; ``action_masks()``, ``rgb_array`` and ``human``
rendering and the registered ``max_episode_steps`` added without a change of dynamics. Since
``random_layout`` is on in the registered id, ``gymnasium.make`` episodes start from drawn
layouts (the moves, rewards and termination rules are unchanged; ``random_layout=False``
gives the former fixed layout).

PettingZoo: :func:`parallel_env` gives the same MDP with one agent per UAV (``uav_0`` ...),
all acting at once; agents that leave the swarm terminate, agents that join appear. Its
``possible_agents`` are all ``uav.max_count`` agent slots (``reset(options={"n_active": k})``
may start any number), so PettingZoo's ``parallel_api_test`` warns that not every possible
agent ended when a frame flew with fewer; in the paper's scenario that is the only warning it
gives (tests/sim/test_env.py).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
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

__all__ = [
    "StrategicCoverageEnv",
    "SwarmParallelEnv",
    "parallel_env",
    "resolve_scenario",
    "episode_layout",
    "ENV_ID",
]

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


def episode_layout(
    scenario: Scenario, model: SystemModel, rng: np.random.Generator
) -> tuple[Scenario, SystemModel]:
    """The scenario and model of one episode with the layout drawn from ``rng``, where the
    scenario leaves it open (see "Seeding" in the module docstring):

    * the device placement, when ``devices.positions_m`` is not given: ``scenario.seed`` (the
      seed of the uniform placement in each cell) is drawn from ``rng``;
    * the launch cells, when ``uav.start_cells`` is not given: ``uav.max_count`` distinct cells
      drawn uniformly among the cells a UAV may enter (eqs. 6-7), non-strategic ones when
      there are enough of them.

    ``model`` is the scenario's own (reused when the placement is fixed)."""
    sc, m = scenario, model
    if sc.devices.positions_m is None and sc.devices.per_cell > 0:
        sc = sc.model_copy(update={"seed": int(rng.integers(0, 2**31 - 1))})
        m = SystemModel.from_scenario(sc)
    if scenario.uav.start_cells is None:
        allowed = m.cell_rate_ok & bool(m.altitude_ok)
        n = sc.uav.max_count
        cands = np.flatnonzero(allowed & ~m.strategic)
        if len(cands) < n:
            cands = np.flatnonzero(allowed)
        if len(cands) >= n:
            starts = rng.choice(cands, size=n, replace=False).astype(np.int64)
            cells = [(int(k) // m.cols, int(k) % m.cols) for k in starts]
            sc = sc.model_copy(update={"uav": sc.uav.model_copy(update={"start_cells": cells})})
            m = dataclasses.replace(m, scenario=sc, start_cells=starts)
    return sc, m


class _SwarmEnvMixin:
    """What both envs share: the scenario, its model, a one-env core, spaces, render, metrics."""

    metadata: dict[str, Any]

    def _setup(
        self,
        scenario: Scenario | dict | str | Path | None,
        n_uav: int | None,
        render_mode: str | None,
        random_layout: bool,
    ) -> None:
        self.scenario = resolve_scenario(scenario, n_uav)
        self._scenario_model = SystemModel.from_scenario(self.scenario)
        self.random_layout = bool(random_layout)
        #: the scenario and model of the current episode (the scenario's own unless
        #: ``random_layout`` drew another device placement or other launch cells)
        self.episode_scenario = self.scenario
        self.model = self._scenario_model
        self.core = SwarmBatch(self.model, 1)
        shape = (N_OBS_CHANNELS, self.model.rows, self.model.cols)
        self._obs_space = spaces.Box(0.0, 1.0, shape, dtype=np.float32)
        self._act_space = spaces.Discrete(N_ACTIONS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None")
        self.render_mode = render_mode

    @property
    def max_frame_steps(self) -> int:
        """Most steps one frame can take: M slots of at most ``uav.max_count`` moves."""
        return self.scenario.mission.slots * self.core.U

    def _new_episode(self, rng: np.random.Generator) -> None:
        """Draw the episode's layout (``random_layout``) and hand ``rng`` to the core."""
        if self.random_layout:
            self.episode_scenario, self.model = episode_layout(
                self.scenario, self._scenario_model, rng
            )
            self.core = SwarmBatch(self.model, 1)
        self.core.rngs[0] = rng

    def render(self):
        if self.render_mode == "ansi":
            return _render_ansi(self.core)
        if self.render_mode == "rgb_array":
            return _render_rgb(self.core)
        if self.render_mode == "human":
            sys.stdout.write(_render_ansi(self.core) + "\n")
            sys.stdout.flush()
        return None

    def metrics(self) -> dict[str, float]:
        """Frame metrics of the current episode (see :meth:`sim.core.SwarmBatch.metrics`)."""
        return {k: float(v[0]) for k, v in self.core.metrics().items()}


class StrategicCoverageEnv(_SwarmEnvMixin, gym.Env):
    """The strategic-coverage MDP as a single-agent Gymnasium env (see the module docstring)."""

    metadata = {"render_modes": ["ansi", "rgb_array", "human"], "render_fps": 4}

    def __init__(
        self,
        scenario: Scenario | dict | str | Path | None = None,
        n_uav: int | None = None,
        render_mode: str | None = None,
        random_layout: bool = False,
    ) -> None:
        self._setup(scenario, n_uav, render_mode, random_layout)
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
        # the layout and the core draw from the env's own np_random: one seed drives everything
        self._new_episode(self.np_random)
        opts = options or {}
        self.core.reset(n_active=opts.get("n_active"), demand=opts.get("demand"))
        self._uav = self._first_active(0)
        if self.render_mode == "human":
            self.render()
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
        if self.render_mode == "human":
            self.render()
        return self._observation(), reward, terminated, truncated, self._info()


class SwarmParallelEnv(_SwarmEnvMixin, ParallelEnv):
    """The strategic-coverage MDP with one PettingZoo agent per UAV, all acting each slot."""

    metadata = {
        "render_modes": ["ansi", "rgb_array", "human"],
        "name": "swarmplan_strategic_coverage_v0",
        "is_parallelizable": True,
        "render_fps": 4,
    }

    def __init__(
        self,
        scenario: Scenario | dict | str | Path | None = None,
        n_uav: int | None = None,
        render_mode: str | None = None,
        random_layout: bool = False,
    ) -> None:
        self._setup(scenario, n_uav, render_mode, random_layout)
        self.possible_agents = [f"uav_{i}" for i in range(self.core.U)]
        self.agents: list[str] = []
        self._rng: np.random.Generator | None = None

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
        # a seed restarts the generator; without one it runs on (Gymnasium's rule)
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
        self._new_episode(self._rng)
        opts = options or {}
        self.core.reset(n_active=opts.get("n_active"), demand=opts.get("demand"))
        self.agents = self._active_agents()
        if self.render_mode == "human":
            self.render()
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
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, infos

    def state(self) -> NDArray[np.float32]:
        return self.core.observe()[0].max(axis=0)


def parallel_env(**kwargs: Any) -> SwarmParallelEnv:
    """PettingZoo constructor: ``sim.env.parallel_env(scenario=..., n_uav=..., render_mode=...,
    random_layout=...)``."""
    return SwarmParallelEnv(**kwargs)
