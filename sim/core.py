"""Batched swarm dynamics: B independent copies of the paper's MDP stepped at once in numpy.

This is the one implementation of the task logic; :mod:`sim.env` wraps it as a Gymnasium env
(B = 1, one UAV per step) and as a PettingZoo ``ParallelEnv`` (B = 1, all UAVs per step), and
:class:`SwarmBatch` itself is the batched form used for fast training.

Slot semantics (one time slot m of the frame):

1. The active UAVs move **in index order**. UAV u's move is checked, in this order:
   off the grid -> collision (the target cell is held by another UAV at that moment: UAVs
   with a smaller index have already moved) -> constraints: the minimum rate (eq. 6) of every
   device in the target cell, the maximum altitude (eq. 7), and the completion-time budget
   D_tot <= T_max (eq. 11). A move that fails any check is *blocked*: the UAV stays where it
   is and is penalised. Hovering is always legal.
2. A legal move costs eq. (12) with tau the flight time (eq. 10) and D_data the target cell's
   collection time (eq. 8); a hover or blocked move costs ``P_oper * hover_s`` (0 in the paper,
   whose D_com counts travel only). Energy is booked to the strategic or the non-strategic
   account of the cell where it is spent (eq. 13's delta).
3. Entering a cell from another cell is a *visit*; a visit to a strategic cell with unmet
   demand serves one unit of it.
4. After all moves: the slot counter advances, UAVs whose battery fell below the low-battery
   share leave to recharge, then scheduled and random joins/leaves of the new slot apply.

Reward of UAV u for its move (Algorithm 1, lines 10-16, with the weights of
:class:`sim.config.RewardWeights`)::

    r = w_valid [legal]  - w_penalty [blocked]  - w_energy * e / e_ref
        + w_strategic * R_Omega [served a strategic unit]      (eq. 17, after the visit)
        + w_coverage [first visit of a non-strategic cell]

and at the end of the frame every active UAV also gets ``-w_unmet * unmet / n_active``. A frame
that ends early (mission complete, or no UAV can move within T_max) also pays every active UAV
the reward of the hovers it would fly in the slots left, ``w_valid - w_energy * P_oper hover_s /
e_ref`` each, so the return of every frame is the fixed-horizon objective of docs/objective.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim._kernels import (
    action_mask_kernel,
    end_slot_kernel,
    move_uav_kernel,
    observe_kernel,
    step_moves_kernel,
)
from sim.model import SystemModel

__all__ = ["SwarmBatch", "N_OBS_CHANNELS", "OBS_CHANNELS", "SlotResult"]

# the move kernels take SwarmBatch._move_arrays() spread out, which numba's typed dispatcher
# signature does not admit to mypy
_MOVE_UAV: Callable[..., None] = move_uav_kernel
_STEP_MOVES: Callable[..., None] = step_moves_kernel

OBS_CHANNELS = (
    "own_position",
    "other_uavs",
    "remaining_demand",
    "strategic",
    "visited",
    "time_left",
    "energy_left",
)
N_OBS_CHANNELS = len(OBS_CHANNELS)


@dataclass
class SlotResult:
    """What :meth:`SwarmBatch.end_slot` reports, each of shape ``(B,)`` or ``(B, U)``."""

    terminal_reward: NDArray[
        np.float64
    ]  # (B, U) end of frame: hover bonus of an early end, unmet penalty
    terminated: NDArray[np.bool_]  # (B,) mission complete, or no UAV can act
    truncated: NDArray[np.bool_]  # (B,) the frame's M slots are over
    joined: NDArray[np.bool_]  # (B, U) joined at the end of this slot
    left: NDArray[np.bool_]  # (B, U) left at the end of this slot


class SwarmBatch:
    """B copies of the swarm MDP.

    Why one class of ~380 lines (over the house's ~300): it is the vectorised state of B
    episodes, and every method reads and writes the same ``(B, U)`` arrays in place for speed
    (reset/set_state, a move, the slot's end, joins and leaves, observations, masks, metrics);
    the model's equations live in :mod:`sim.model`, :mod:`sim.energy` and :mod:`sim.channel`.

    :param model: the scenario's :class:`~sim.model.SystemModel`.
    :param batch_size: B.
    :param n_slots: agent slots U (defaults to the scenario's ``uav.max_count``).
    """

    def __init__(self, model: SystemModel, batch_size: int = 1, n_slots: int | None = None) -> None:
        self.model = model
        sc = model.scenario
        self.B = int(batch_size)
        self.U = int(n_slots or sc.uav.max_count)
        self.n_cells = model.n_cells
        self.M = sc.mission.slots
        # the slots' budget: T_max less the climb before the first slot (0 in the paper's model)
        self.t_max_s = sc.mission.t_max_s - model.launch_s
        self.w = sc.reward
        self._hover_e = sc.uav.p_oper_w * sc.uav.hover_s
        self._hover_s = sc.uav.hover_s
        self._move_e = np.empty((self.n_cells, 5))  # energy of a legal move into cell c by action a
        for a in range(5):
            self._move_e[:, a] = model.move_energy_j(
                np.full(self.n_cells, a), np.arange(self.n_cells)
            )
        self._move_s = model.action_travel_s[None, :] + model.cell_data_s[:, None]  # (n_cells, 5)
        self._move_s[:, 0] = self._hover_s
        self._move_e[:, 0] = self._hover_e
        self._cell_ok = model.cell_rate_ok & model.altitude_ok
        #: the shortest legal move (s): a UAV with less time left can only hover
        self._min_move = float(np.min(self._move_s[:, 1:]))
        self._random_events = sc.swarm.join_prob > 0 or sc.swarm.leave_prob > 0
        self._starts = model.start_cells
        if len(self._starts) < self.U:
            raise ValueError(
                f"n_slots {self.U} exceeds the scenario's {len(self._starts)} start cells"
            )
        self._ar = np.arange(self.B)
        w = sc.reward
        self._weights = np.array(
            [w.valid, w.penalty, w.energy, w.strategic, w.coverage], dtype=float
        )
        self._schedule: dict[int, tuple[int, int]] = {}
        for ev in sc.swarm.schedule:
            j, lv = self._schedule.get(ev.slot, (0, 0))
            self._schedule[ev.slot] = (j + ev.join, lv + ev.leave)
        self.rngs: list[np.random.Generator] = [np.random.default_rng(i) for i in range(self.B)]
        self._alloc()

    # ------------------------------------------------------------------ state
    def _alloc(self) -> None:
        before = set(vars(self))
        self._alloc_arrays()
        #: every per-env state array (first axis B), in allocation order: what clone() copies
        self.state_fields = tuple(k for k in vars(self) if k not in before)

    def clone(self, env_ids: NDArray[np.int64] | list[int]) -> SwarmBatch:
        """A new batch whose env k is an independent copy of this batch's env ``env_ids[k]``
        (state arrays and random generators), for search and rollouts from a snapshot."""
        import copy

        idx = np.asarray(env_ids, dtype=np.int64)
        new = SwarmBatch(self.model, len(idx), n_slots=self.U)
        for name in self.state_fields:
            setattr(new, name, getattr(self, name)[idx].copy())
        new.rngs = [copy.deepcopy(self.rngs[int(i)]) for i in idx]
        return new

    def _alloc_arrays(self) -> None:
        B, U, C = self.B, self.U, self.n_cells
        self.pos = np.full((B, U), -1, dtype=np.int64)
        self.active = np.zeros((B, U), dtype=bool)
        self.slot = np.zeros(B, dtype=np.int64)
        self.time_used_s = np.zeros((B, U))
        self.data_s = np.zeros((B, U))
        self.energy_j = np.zeros((B, U))
        self.energy_strategic_j = np.zeros((B, U))
        self.energy_non_strategic_j = np.zeros((B, U))
        self.battery_j = np.zeros((B, U))
        self.occupancy = np.zeros((B, C), dtype=np.int64)
        self.visits = np.zeros((B, C), dtype=np.int64)
        self.covered = np.zeros((B, C), dtype=bool)
        self.demand = np.zeros((B, C), dtype=np.int64)
        self.remaining = np.zeros((B, C), dtype=np.int64)
        self.remaining_total = np.zeros(B, dtype=np.int64)
        self.strategic = np.zeros((B, C), dtype=bool)
        self.blocked_count = np.zeros((B, U), dtype=np.int64)
        self.done = np.zeros(B, dtype=bool)
        self.ever_active = np.zeros((B, U), dtype=bool)

    def reset(
        self,
        seeds: list[int | None] | None = None,
        *,
        n_active: NDArray[np.int64] | int | None = None,
        demand: NDArray[np.int64] | None = None,
        battery_fraction: NDArray[np.float64] | float = 1.0,
        env_ids: NDArray[np.int64] | None = None,
    ) -> None:
        """Start a new frame in the envs ``env_ids`` (all by default).

        :param seeds: one seed per reset env (``None`` keeps that env's generator running).
        :param n_active: UAVs active at the start, scalar or ``(len(env_ids),)``;
            default the scenario's ``uav.count``.
        :param demand: per-cell demand ``(len(env_ids), n_cells)``; default the scenario's.
        :param battery_fraction: initial battery share, scalar or ``(len(env_ids), U)``.
        """
        ids = self._ar if env_ids is None else np.asarray(env_ids, dtype=np.int64)
        if seeds is not None:
            if len(seeds) != len(ids):
                raise ValueError(f"seeds has {len(seeds)} entries for {len(ids)} envs")
            for i, s in zip(ids, seeds, strict=True):
                if s is not None:
                    self.rngs[i] = np.random.default_rng(s)
        sc = self.model.scenario
        k = np.broadcast_to(np.asarray(sc.uav.count if n_active is None else n_active), ids.shape)
        if np.any(k > self.U) or np.any(k < 0):
            raise ValueError(f"n_active must be 0..{self.U}")
        dem = np.broadcast_to(
            self.model.demand if demand is None else np.asarray(demand), (len(ids), self.n_cells)
        )
        slots = np.arange(self.U)[None, :]
        act = slots < k[:, None]
        self.active[ids] = act
        self.ever_active[ids] = act
        self.pos[ids] = np.where(act, self._starts[None, : self.U], -1)
        self.slot[ids] = 0
        for arr in (
            self.time_used_s,
            self.data_s,
            self.energy_j,
            self.energy_strategic_j,
            self.energy_non_strategic_j,
        ):
            arr[ids] = 0.0
        self.battery_j[ids] = (
            np.broadcast_to(battery_fraction, (len(ids), self.U)) * sc.uav.battery_j
        )
        self.blocked_count[ids] = 0
        occ = np.zeros((len(ids), self.n_cells), dtype=np.int64)
        rows = np.repeat(np.arange(len(ids)), self.U)
        p = self.pos[ids].ravel()
        np.add.at(occ, (rows[p >= 0], p[p >= 0]), 1)
        self.occupancy[ids] = occ
        self.visits[ids] = 0
        self.covered[ids] = False
        self.demand[ids] = dem
        self.remaining[ids] = dem
        self.remaining_total[ids] = dem.sum(axis=1)
        self.strategic[ids] = dem > 0
        self.done[ids] = False
        self._apply_events(ids, np.zeros(len(ids), dtype=np.int64))

    def set_state(
        self,
        b: int,
        *,
        cells: dict[int, int],
        slot: int = 0,
        remaining: NDArray[np.int64] | None = None,
        covered: NDArray[np.bool_] | None = None,
        time_used_s: dict[int, float] | None = None,
        battery_fraction: dict[int, float] | None = None,
    ) -> None:
        """Put env ``b`` in a mid-frame state (the service replans from telemetry).

        :param cells: UAV slot -> flat cell index of each *active* UAV.
        :param remaining: unmet demand per cell ``(n_cells,)`` (default: the full demand).
        :param covered: cells already visited ``(n_cells,)``.
        """
        sc = self.model.scenario
        if len(set(cells.values())) != len(cells):
            raise ValueError("two UAVs in one cell")
        self.reset(env_ids=np.array([b]), n_active=0)
        for u, c in cells.items():
            if not (0 <= u < self.U and 0 <= c < self.n_cells):
                raise ValueError(
                    f"UAV {u} at cell {c}: slot must be 0..{self.U - 1}, cell 0..{self.n_cells - 1}"
                )
            self.active[b, u] = True
            self.ever_active[b, u] = True
            self.pos[b, u] = c
            self.occupancy[b, c] += 1
            self.battery_j[b, u] = (battery_fraction or {}).get(u, 1.0) * sc.uav.battery_j
            self.time_used_s[b, u] = (time_used_s or {}).get(u, 0.0)
        self.slot[b] = slot
        if remaining is not None:
            self.remaining[b] = np.minimum(np.asarray(remaining, dtype=np.int64), self.demand[b])
            self.remaining_total[b] = self.remaining[b].sum()
        if covered is not None:
            self.covered[b] = np.asarray(covered, dtype=bool)

    # ------------------------------------------------------------------ dynamics
    def move_uav(self, u: int, action: NDArray[np.int64]) -> NDArray[np.float64]:
        """Apply UAV ``u``'s action ``(B,)`` in every env; returns its reward ``(B,)``.

        Envs where UAV u is inactive or the frame is done are left unchanged (reward 0).
        The arithmetic is :func:`sim._kernels.move_uav_kernel`.
        """
        a = np.ascontiguousarray(action, dtype=np.int64).reshape(self.B)
        out = np.empty(self.B)
        _MOVE_UAV(u, a, *self._move_arrays(), out)
        return out

    def _move_arrays(self) -> tuple[Any, ...]:
        """What the move kernels read and write after the actions: the state arrays, the
        model's tables and the reward weights, in their argument order."""
        return (
            self.active, self.done, self.pos, self.model.move_target, self.occupancy,
            self._move_s, self._move_e, self._cell_ok, self.model.cell_data_s, self.t_max_s,
            self.time_used_s, self.data_s, self.energy_j, self.energy_strategic_j,
            self.energy_non_strategic_j, self.battery_j, self.blocked_count, self.visits,
            self.covered, self.remaining, self.remaining_total, self.strategic, self._weights,
            self.model.energy_ref_j,
        )  # fmt: skip

    def end_slot(self) -> SlotResult:
        """Close the slot in every env that is not done (see the module docstring, step 4; the
        tests are :func:`sim._kernels.end_slot_kernel`)."""
        live = ~self.done
        self.slot += live
        sc = self.model.scenario
        joined = np.zeros((self.B, self.U), dtype=bool)
        # low battery: leave to recharge
        low = (
            self.active
            & live[:, None]
            & (self.battery_j < sc.uav.low_battery_fraction * sc.uav.battery_j)
        )
        left = low.copy()
        if low.any():
            self._deactivate(low)
        ids = np.flatnonzero(live)
        if len(ids) and self._events_possible(self.slot[ids]):
            j, lv = self._apply_events(ids, self.slot[ids])
            joined[ids] |= j
            left[ids] |= lv
        terminal = np.empty((self.B, self.U))
        term = np.empty(self.B, dtype=bool)
        trunc = np.empty(self.B, dtype=bool)
        # an early end pays the legal hovers of the slots left, so that finishing early never
        # lowers the return: every frame's return is the fixed-horizon objective of M slots
        hover_r = self.w.valid - self.w.energy * self._hover_e / self.model.energy_ref_j
        end_slot_kernel(
            live, self.slot, self.M, self.active, self.remaining_total, self.covered,
            self.time_used_s, self._min_move, self.t_max_s, float(self.w.unmet_demand), hover_r,
            self.done, terminal, term, trunc,
        )  # fmt: skip
        return SlotResult(
            terminal_reward=terminal, terminated=term, truncated=trunc, joined=joined, left=left
        )

    def step(self, actions: NDArray[np.int64]) -> tuple[NDArray[np.float64], SlotResult]:
        """One whole slot: every UAV's action ``(B, U)``; returns rewards ``(B, U)`` (the moves
        are :meth:`move_uav` for u = 0..U-1, in one call: :func:`sim._kernels.step_moves_kernel`)."""
        a = np.ascontiguousarray(actions, dtype=np.int64).reshape(self.B, self.U)
        rewards = np.empty((self.B, self.U))
        _STEP_MOVES(a, *self._move_arrays(), rewards)
        res = self.end_slot()
        rewards += res.terminal_reward
        return rewards, res

    def _events_possible(self, slots: NDArray[np.int64]) -> bool:
        """Whether a join or leave can happen at the end of one of these slots (random events,
        or a scheduled one at one of them): :meth:`_apply_events` has nothing to do otherwise."""
        if self._random_events:
            return True
        return bool(self._schedule) and any(int(s) in self._schedule for s in np.unique(slots))

    def _min_move_s(self) -> float:
        return self._min_move

    # ------------------------------------------------------------------ joins and leaves
    def _deactivate(self, mask: NDArray[np.bool_]) -> None:
        b, u = np.nonzero(mask)
        np.add.at(self.occupancy, (b, self.pos[b, u]), -1)
        self.pos[b, u] = -1
        self.active[b, u] = False

    def _join_one(self, b: int) -> int:
        """Activate the lowest slot of env b not yet used in this frame at its launch cell (or the
        first free launch cell); returns the slot or -1 when no slot or launch cell is free.

        A UAV that left and comes back within the frame takes a fresh slot (a new agent), so
        that agents never revive (PettingZoo's rule) and per-slot accounts stay per flight."""
        free = np.flatnonzero(~self.active[b] & ~self.ever_active[b])
        if len(free) == 0:
            return -1
        u = int(free[0])
        cands = [self._starts[u]] + [c for c in self._starts if c != self._starts[u]]
        for c in cands:
            if self.occupancy[b, c] == 0:
                self.active[b, u] = True
                self.ever_active[b, u] = True
                self.pos[b, u] = c
                self.occupancy[b, c] += 1
                self.battery_j[b, u] = self.model.scenario.uav.battery_j
                self.time_used_s[b, u] = 0.0
                return u
        return -1

    def _leave_one(self, b: int, u: int | None = None) -> int:
        act = np.flatnonzero(self.active[b])
        if len(act) == 0:
            return -1
        u = int(act[-1]) if u is None else u
        m = np.zeros((self.B, self.U), dtype=bool)
        m[b, u] = True
        self._deactivate(m)
        return u

    def _apply_events(
        self, ids: NDArray[np.int64], slots: NDArray[np.int64]
    ) -> tuple[NDArray, NDArray]:
        sw = self.model.scenario.swarm
        joined = np.zeros((len(ids), self.U), dtype=bool)
        left = np.zeros((len(ids), self.U), dtype=bool)
        random_events = self._random_events
        for k, (b, s) in enumerate(zip(ids, slots, strict=True)):
            nj, nl = self._schedule.get(int(s), (0, 0))
            for _ in range(nl):
                u = self._leave_one(b)
                if u >= 0:
                    left[k, u] = True
            for _ in range(nj):
                u = self._join_one(b)
                if u >= 0:
                    joined[k, u] = True
            if random_events and s > 0:
                x = self.rngs[b].random(3)
                if x[0] < sw.leave_prob and self.active[b].sum() > sw.min_uavs:
                    act = np.flatnonzero(self.active[b])
                    u = self._leave_one(b, int(act[int(x[2] * len(act))]))
                    left[k, u] = True
                if x[1] < sw.join_prob:
                    u = self._join_one(b)
                    if u >= 0:
                        joined[k, u] = True
        return joined, left

    # ------------------------------------------------------------------ observations
    def observe(
        self, out: NDArray[np.float32] | None = None, only_uav: int = -1
    ) -> NDArray[np.float32]:
        """Per-UAV observation ``(B, U, 7, rows, cols)`` in [0, 1], channels :data:`OBS_CHANNELS`.

        Inactive slots get all zeros; the shape does not depend on the swarm size. With
        ``only_uav`` set, only that UAV's planes of ``out`` are (re)written.
        """
        B, U, C = self.B, self.U, self.n_cells
        if out is None:
            out = np.empty((B, U, N_OBS_CHANNELS, C), dtype=np.float32)
        flat = out.reshape(B, U, N_OBS_CHANNELS, C)
        observe_kernel(
            flat, self.active, self.pos, self.occupancy, self.remaining, self.demand,
            self.strategic, self.covered, self.time_used_s, self.t_max_s, self.slot, float(self.M),
            self.battery_j, self.model.scenario.uav.battery_j, only_uav,
        )  # fmt: skip
        return flat.reshape(B, U, N_OBS_CHANNELS, self.model.rows, self.model.cols)

    def action_mask(self) -> NDArray[np.bool_]:
        """Moves that would be legal for each UAV now ``(B, U, 5)`` (ignores UAVs that move
        earlier in the same slot). Hover is always legal for an active UAV."""
        out = np.empty((self.B, self.U, 5), dtype=bool)
        action_mask_kernel(
            out, self.active, self.pos, self.model.move_target, self.occupancy, self._move_s,
            self._cell_ok, self.time_used_s, self.t_max_s,
        )  # fmt: skip
        return out

    # ------------------------------------------------------------------ metrics
    def metrics(self) -> dict[str, NDArray[np.float64]]:
        """Per-env frame metrics, each ``(B,)``."""
        strat = self.strategic
        dem = np.where(strat, self.demand, 1)
        sat_cell = np.where(strat, np.minimum(1.0, self.visits / dem), 0.0)
        n_str = np.maximum(strat.sum(axis=1), 1)
        sat = np.where(strat.any(axis=1), sat_cell.sum(axis=1) / n_str, 1.0)
        return {
            "demand_satisfaction": sat,
            "coverage": self.covered.mean(axis=1),
            "energy_j": self.energy_j.sum(axis=1),
            "energy_strategic_j": self.energy_strategic_j.sum(axis=1),
            "energy_non_strategic_j": self.energy_non_strategic_j.sum(axis=1),
            "completion_time_s": self.time_used_s.max(axis=1)
            + np.where(self.ever_active.any(axis=1), self.model.launch_s, 0.0),
            "unmet_demand": self.remaining_total.astype(float),
            "blocked_moves": self.blocked_count.sum(axis=1).astype(float),
        }
