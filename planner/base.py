"""One planner interface for every algorithm, and the plan it produces.

A planner maps the swarm state to each UAV's next move (:meth:`Planner.actions`, vectorised
over a :class:`~sim.core.SwarmBatch`), and rolls that out into a :class:`Plan`: each UAV's
cell sequence over the rest of the time frame, with the metrics the model predicts for it.
The service, the CLI and the experiments reach every planner by name through :func:`get_planner`.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.config import Scenario
from sim.core import SwarmBatch
from sim.errors import SwarmplanError
from sim.model import SystemModel
from sim.plan_types import StrategicDemand, UavRoute

__all__ = [
    "SwarmState",
    "Plan",
    "Planner",
    "FramePlanner",
    "register_planner",
    "get_planner",
    "planner_names",
    "UnknownPlannerError",
]


class UnknownPlannerError(SwarmplanError, KeyError):
    def __init__(self, name: str, known: list[str]) -> None:
        super().__init__(f"planner {name!r} is unknown; choose one of {', '.join(known)}")
        self.name = name

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


@dataclass(frozen=True)
class SwarmState:
    """What a planner needs to know mid-frame (all cells as ``(row, col)``).

    :param cells: UAV id -> current cell of each active UAV.
    :param slot: time slots of the frame already flown.
    :param remaining_demand: strategic cell -> unmet demand (default: the scenario's full demand).
    :param visited: cells already visited this frame.
    :param time_used_s: UAV id -> D_tot already spent.
    :param battery_fraction: UAV id -> battery share left.
    """

    cells: dict[int, tuple[int, int]]
    slot: int = 0
    remaining_demand: dict[tuple[int, int], int] | None = None
    visited: frozenset[tuple[int, int]] = frozenset()
    time_used_s: dict[int, float] = field(default_factory=dict)
    battery_fraction: dict[int, float] = field(default_factory=dict)

    @classmethod
    def initial(cls, scenario: Scenario, n_uav: int | None = None) -> SwarmState:
        n = scenario.uav.count if n_uav is None else n_uav
        starts = scenario.start_cells()
        cells: dict[int, tuple[int, int]] = {}
        for u in range(n):
            r, c = starts[u]
            cells[u] = (r, c)
        return cls(cells=cells)


@dataclass
class Plan:
    """A planner's output: each UAV's route over the rest of the frame and what the model
    predicts for it. Satisfies :class:`sim.plan_types.RoutePlan` (what the bridge reads).

    :param algo: the planner's registered name.
    :param grid: ``(rows, cols)`` of the scenario's grid.
    :param strategic: the strategic cells and demands the plan was made for.
    :param uavs: one route per UAV, by id (``cells[0]`` the start cell, each later entry one slot).
    :param predicted: the model's metrics of the rolled-out plan (``demand_satisfaction``,
        ``coverage``, ``energy_j``, ``energy_strategic_j``, ``energy_non_strategic_j``,
        ``completion_time_s``).
    :param decision_ms: mean wall time of one :meth:`Planner.actions` call.
    :param extra: planner-specific entries, merged into :meth:`to_json` (``solve_ms``, ...).
    """

    algo: str
    grid: tuple[int, int]
    strategic: tuple[StrategicDemand, ...]
    uavs: tuple[UavRoute, ...]
    predicted: dict[str, float]
    decision_ms: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def n_uav(self) -> int:
        return len(self.uavs)

    def route(self, uav_id: int) -> UavRoute:
        """The route of UAV ``uav_id``; ``KeyError`` if the plan has none."""
        for u in self.uavs:
            if u.id == uav_id:
                return u
        raise KeyError(uav_id)

    def to_json(self) -> dict[str, Any]:
        """The JSON object of ``swarmplan plan --json`` (the service stores it as is)."""
        out = {
            "algo": self.algo,
            "n_uav": self.n_uav,
            "grid": list(self.grid),
            "strategic": [s.to_json() for s in self.strategic],
            "uavs": [u.to_json() for u in self.uavs],
            "predicted": self.predicted,
            "decision_ms": self.decision_ms,
        }
        out.update(self.extra)
        return out


class Planner(ABC):
    """Base class: implement :meth:`actions`; :meth:`plan` rolls it out through the model.

    After :meth:`plan`, ``solve_ms`` holds the time spent in :meth:`begin_frame` (meta's
    adaptation, exact's search), which ``decision_ms`` (the mean time of one :meth:`actions`
    call) does not include.
    """

    name: str = "base"
    solve_ms: float = 0.0
    #: the same scenario and state always give the same plan (no clock, no unseeded draw): the
    #: service may answer a repeated request from its memo (:mod:`api.mission.planner_pool`)
    deterministic: bool = False

    def __init__(self, scenario: Scenario, **kwargs: Any) -> None:
        self.scenario = scenario
        self.model = SystemModel.from_scenario(scenario)

    @abstractmethod
    def actions(self, core: SwarmBatch) -> NDArray[np.int64]:
        """Next move of every UAV slot in every env, shape ``(B, U)`` (ignored where inactive)."""

    def begin_frame(self, core: SwarmBatch) -> None:
        """Called once before a rollout starts (planners with memory reset it here)."""

    def plan(self, state: SwarmState | None = None) -> Plan:
        """Roll the policy out from ``state`` to the end of the frame."""
        state = state or SwarmState.initial(self.scenario)
        core = state_to_core(self.model, state)
        t0 = time.perf_counter()
        self.begin_frame(core)
        self.solve_ms = 1000.0 * (time.perf_counter() - t0)
        cols = self.model.cols
        ids = sorted(state.cells)
        tracks: dict[int, list[list[int]]] = {u: [list(state.cells[u])] for u in ids}
        decide_s = 0.0
        n_decisions = 0
        while not core.done[0]:
            t0 = time.perf_counter()
            a = self.actions(core)
            decide_s += time.perf_counter() - t0
            n_decisions += 1
            core.step(a)
            for u in ids:
                p = core.pos[0, u]
                if p >= 0:
                    tracks[u].append([int(p // cols), int(p % cols)])
        return plan_from_core(
            algo=self.name,
            core=core,
            tracks=tracks,
            decision_ms=1000.0 * decide_s / max(n_decisions, 1),
        )


class FramePlanner(Planner):
    """A planner that solves the whole frame in :meth:`begin_frame` and then flies the stored
    moves: ``self._seq[b][k]`` is env b's joint action ``(U',)`` k slots after
    ``self._start_slot[b]`` (``exact``'s program, ``pomo``'s search)."""

    _seq: list
    _start_slot: NDArray[np.int64]

    def actions(self, core: SwarmBatch) -> NDArray[np.int64]:
        if getattr(self, "_seq", None) is None or len(self._seq) != core.B:
            self.begin_frame(core)
        out = np.zeros((core.B, core.U), dtype=np.int64)
        for b in range(core.B):
            k = int(core.slot[b] - self._start_slot[b])
            seq = self._seq[b]
            if 0 <= k < len(seq):
                row = np.asarray(seq[k], dtype=np.int64)[: core.U]
                out[b, : len(row)] = row
        return out


def state_to_core(model: SystemModel, state: SwarmState) -> SwarmBatch:
    """A one-env :class:`SwarmBatch` in ``state`` (UAV ids are agent slots)."""
    n_slots = max(model.scenario.uav.max_count, max(state.cells, default=0) + 1)
    core = SwarmBatch(model, 1, n_slots=min(n_slots, len(model.start_cells)))
    cols = model.cols
    remaining = None
    if state.remaining_demand is not None:
        remaining = np.zeros(model.n_cells, dtype=np.int64)
        for (r, c), k in state.remaining_demand.items():
            remaining[r * cols + c] = k
    covered = np.zeros(model.n_cells, dtype=bool)
    for r, c in state.visited:
        covered[r * cols + c] = True
    core.set_state(
        0,
        cells={u: r * cols + c for u, (r, c) in state.cells.items()},
        slot=state.slot,
        remaining=remaining,
        covered=covered,
        time_used_s=state.time_used_s,
        battery_fraction=state.battery_fraction,
    )
    return core


def plan_from_core(
    *, algo: str, core: SwarmBatch, tracks: dict[int, list[list[int]]], decision_ms: float
) -> Plan:
    model = core.model
    m = {k: float(v[0]) for k, v in core.metrics().items()}
    return Plan(
        algo=algo,
        grid=(model.rows, model.cols),
        strategic=tuple(
            StrategicDemand(cell=(int(s.cell[0]), int(s.cell[1])), demand=int(s.demand))
            for s in model.scenario.strategic
        ),
        uavs=tuple(
            UavRoute(id=u, cells=tuple((r, c) for r, c in cells)) for u, cells in tracks.items()
        ),
        predicted={
            "demand_satisfaction": m["demand_satisfaction"],
            "coverage": m["coverage"],
            "energy_j": m["energy_j"],
            "energy_strategic_j": m["energy_strategic_j"],
            "energy_non_strategic_j": m["energy_non_strategic_j"],
            "completion_time_s": m["completion_time_s"],
        },
        decision_ms=decision_ms,
    )


_REGISTRY: dict[str, Callable[..., Planner]] = {}


def register_planner(name: str) -> Callable[[type[Planner]], type[Planner]]:
    """Class decorator: make a planner reachable by ``get_planner(name, scenario)``."""

    def deco(cls: type[Planner]) -> type[Planner]:
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return deco


def planner_names() -> list[str]:
    _load_builtin()
    return sorted(_REGISTRY)


def get_planner(name: str, scenario: Scenario, **kwargs: Any) -> Planner:
    """The planner called ``name`` for ``scenario`` (learned planners load their shipped policy)."""
    _load_builtin()
    if name not in _REGISTRY:
        raise UnknownPlannerError(name, sorted(_REGISTRY))
    return _REGISTRY[name](scenario, **kwargs)


def _load_builtin() -> None:
    import importlib

    for mod in (
        "planner.baselines.classical",
        "planner.exact.planner",
        "planner.baselines.learned",
        "planner.pomo.planner",
    ):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as err:
            if err.name != mod:
                raise
