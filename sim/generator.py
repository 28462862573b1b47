"""Seeded scenario generator: layouts the planners never saw, for training and a held-out benchmark.

:func:`generate_scenario` turns one integer seed into one valid :class:`~sim.config.Scenario`,
deterministically (the same seed gives the same scenario on every machine: all draws come from
one ``numpy.random.Generator`` seeded from ``SeedSequence([GENERATOR_STREAM, seed])``, and
nothing else draws random numbers).

What a generated scenario varies (defaults; each range is a keyword of :func:`generate_scenario`):

======================  ====================================================================
value                   how it is drawn
======================  ====================================================================
grid                    rows and cols independently in 4..12 (rectangular grids included)
area                    rows x 88 m by cols x 88 m: the paper's cell size (440 m / 5)
environment             uniform over every preset of :data:`sim.config.ENVIRONMENT_PRESETS`
altitude                60..140 m in steps of 5 m (always under eq. 7's ceiling, see below)
UAVs at the start U     3..12, at most one UAV per three cells (a 4 x 4 grid gets 3..5), and
                        cells x M x (U + joins) <= 30 000, the exact planner's size cap
                        (a 12 x 12 grid gets 3..5 UAVs, 8 x 8 up to 12)
joins and leaves        0..2 events in ``swarm.schedule`` at slots 1..M-2, each joining or
                        leaving 1..2 UAVs; the swarm never drops below max(1, U - 2) UAVs;
                        ``uav.max_count`` = U + all joins (a UAV that joins takes a fresh slot)
                        and no random join/leave probability (the exact planner needs a known
                        schedule)
slots M                 rows + cols + 14 (24 on the paper's 5 x 5 grid)
T_max                   M x 200/24 s (the paper's 200 s per 24 slots) x 0.85..1.15, to 10 s
strategic cells         1..6 cells with demand 1..5 each, on reachable cells
devices                 1..4 per cell, each within 14 m (per axis) of its cell centre
unreachable cells       0..max(1, cells // 8) cells (never a strategic or a launch cell) that
                        also hold one *edge device* 39..43 m (per axis) from the centre
======================  ====================================================================

**Cells made unreachable by eqs. 6-7.** Eq. (7) bounds the altitude of the whole swarm, so making
it fail would forbid every cell: every generated altitude is kept below its ceiling (about 12 km
for these presets) and eq. (7) never binds. Eq. (6) is per device: a cell is forbidden when one
of its devices' rate (eq. 5) from a UAV over the cell centre is below the minimum rate
rho(lb). An edge device is farther from the centre (55..61 m horizontally) than any ordinary
device (at most 19.8 m), so its rate is lower (the rate falls with horizontal distance at a fixed
altitude). When a scenario has unreachable cells, ``channel.min_rate_bps`` is set halfway
between the best edge-device rate and the worst ordinary-device rate, so eq. (6) fails in
exactly the cells with an edge device. The generator checks this with
:class:`sim.model.SystemModel` (``cell_rate_ok``) and also checks that every strategic cell can be
reached from a launch cell through allowed cells within M slots and T_max; when a draw of
unreachable cells would cut one off, it draws again (at most 20 times, then it keeps none).

**Seed policy.** Seeds ``0 <= seed < EVAL_SEED_BASE`` may be used for training. Seeds from
:data:`EVAL_SEED_BASE` (1 000 000) up are reserved for evaluation: evaluation case k uses seed
``EVAL_SEED_BASE + k`` (``swarmplan experiment heldout --seed S`` uses cases S, S+1, ...).
A trainer calls :func:`check_training_seed` on every generator seed it draws; it raises
:class:`ReservedSeedError` for a reserved one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sim.config import ENVIRONMENT_PRESETS, Scenario, parse_scenario
from sim.errors import SwarmplanError
from sim.grid import cell_centers_m, hop_distances, move_table
from sim.model import SystemModel

__all__ = [
    "CELL_SIZE_M",
    "EVAL_SEED_BASE",
    "EXACT_MAX_SIZE",
    "GENERATOR_STREAM",
    "GeneratorError",
    "ReservedSeedError",
    "check_training_seed",
    "eval_seeds",
    "generate_scenario",
    "is_eval_seed",
    "training_seeds",
    "unreachable_cells",
]

#: The paper's cell size: 440 m / 5 cells.
CELL_SIZE_M = 88.0
#: The exact planner's default cap on cells x slots x UAVs (``planner.exact.planner.DEFAULT_MAX_SIZE``;
#: sim cannot import planner, a test checks that the two agree).
EXACT_MAX_SIZE = 30_000
#: First seed reserved for evaluation; evaluation case k uses seed EVAL_SEED_BASE + k.
EVAL_SEED_BASE = 1_000_000
#: Mixed into every generator seed so that its stream differs from other uses of the same integer.
GENERATOR_STREAM = 0x5C3A_61E0

_NORMAL_HALF_M = 14.0  # ordinary devices: |dx|, |dy| <= 14 m of the centre (<= 19.8 m)
_EDGE_MIN_M, _EDGE_MAX_M = 39.0, 43.0  # edge devices: 39..43 m per axis (55..61 m)
_REDRAWS = 20


class GeneratorError(SwarmplanError, ValueError):
    """A generator option is out of range (the message names it and the allowed range)."""


class ReservedSeedError(SwarmplanError, ValueError):
    """A seed reserved for evaluation was asked for training.

    :param seed: the seed that was refused.
    """

    def __init__(self, seed: int) -> None:
        self.seed = int(seed)
        super().__init__(
            f"generator seed {seed} is reserved for evaluation (seeds >= {EVAL_SEED_BASE}); "
            f"training may use seeds 0..{EVAL_SEED_BASE - 1}"
        )


def is_eval_seed(seed: int) -> bool:
    """True for a seed reserved for evaluation (``seed >= EVAL_SEED_BASE``)."""
    return int(seed) >= EVAL_SEED_BASE


def check_training_seed(seed: int) -> int:
    """Return ``seed`` when training may use it; raise :class:`ReservedSeedError` when it is
    reserved for evaluation and :class:`GeneratorError` when it is negative."""
    if int(seed) != seed or seed < 0:
        raise GeneratorError(f"generator seed: {seed!r} is not a seed; give an integer >= 0")
    if is_eval_seed(seed):
        raise ReservedSeedError(int(seed))
    return int(seed)


def training_seeds(n: int, *, start: int = 0) -> list[int]:
    """``n`` training seeds ``start, start + 1, ...``; raises :class:`ReservedSeedError` if the
    range reaches the evaluation seeds."""
    if n < 0:
        raise GeneratorError(f"training_seeds: n={n} must be >= 0")
    seeds = list(range(int(start), int(start) + int(n)))
    for s in (seeds[0], seeds[-1]) if seeds else ():
        check_training_seed(s)
    return seeds


def eval_seeds(n: int, *, start: int = 0) -> list[int]:
    """The seeds of evaluation cases ``start .. start + n - 1``: ``EVAL_SEED_BASE + k``."""
    if n < 0 or start < 0:
        raise GeneratorError(f"eval_seeds: n={n} and start={start} must be >= 0")
    return [EVAL_SEED_BASE + k for k in range(int(start), int(start) + int(n))]


def _check_range(name: str, lo: int, hi: int, *, floor: int, ceil: int) -> None:
    if not (floor <= lo <= hi <= ceil):
        raise GeneratorError(
            f"generate_scenario: {name}=({lo}, {hi}) must satisfy {floor} <= low <= high <= {ceil}"
        )


def unreachable_cells(model: SystemModel) -> list[tuple[int, int]]:
    """(row, col) of every cell that eqs. (6)-(7) forbid in ``model`` (row-major order)."""
    bad = ~(model.cell_rate_ok & model.altitude_ok)
    return [(int(k // model.cols), int(k % model.cols)) for k in np.flatnonzero(bad)]


def _hops_from(starts: Sequence[int], allowed: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Fewest grid moves from any of ``starts`` to each cell through allowed cells; -1 unreached.
    Shape ``(rows * cols,)``."""
    return hop_distances(move_table(rows, cols), np.asarray(allowed, dtype=bool), [list(starts)])[0]


def generate_scenario(
    seed: int,
    *,
    side: tuple[int, int] = (4, 12),
    uavs: tuple[int, int] = (3, 12),
    strategic: tuple[int, int] = (1, 6),
    demand: tuple[int, int] = (1, 5),
    max_events: int = 2,
    unreachable: bool = True,
    max_size: int | None = EXACT_MAX_SIZE,
    environments: Sequence[str] | None = None,
    name: str | None = None,
) -> Scenario:
    """One valid scenario drawn from ``seed`` (see the module docstring for every range).

    :param seed: generator seed (>= 0); see the seed policy in the module docstring.
    :param side: (low, high) of the grid's rows and of its cols, cells; within 2..64.
    :param uavs: (low, high) of U, the UAVs active at the start; U is also capped at one UAV per
        three cells (at least ``low``).
    :param strategic: (low, high) number of strategic cells.
    :param demand: (low, high) demand phi of each strategic cell, visits per frame.
    :param max_events: most join/leave events in ``swarm.schedule`` (0: a fixed swarm).
    :param unreachable: whether some cells are made unreachable by eq. (6).
    :param max_size: cap on cells x slots x (U + joins), the size of the exact planner's program
        (``None``: no cap); kept whenever ``uavs[0]`` allows it.
    :param environments: presets to draw from (default: every one of ENVIRONMENT_PRESETS).
    :param name: scenario name (default ``gen-<seed>``).
    :returns: a validated :class:`~sim.config.Scenario`.
    :raises GeneratorError: an option out of range.
    """
    if int(seed) != seed or seed < 0:
        raise GeneratorError(f"generate_scenario: seed={seed!r} must be an integer >= 0")
    _check_range("side", *side, floor=2, ceil=64)
    _check_range("uavs", *uavs, floor=1, ceil=32)
    _check_range("strategic", *strategic, floor=0, ceil=64)
    _check_range("demand", *demand, floor=1, ceil=1000)
    if max_size is not None and max_size < 1:
        raise GeneratorError(f"generate_scenario: max_size={max_size} must be >= 1 or None")
    if not 0 <= max_events <= 8:
        raise GeneratorError(f"generate_scenario: max_events={max_events} must be within 0..8")
    envs = list(environments) if environments is not None else list(ENVIRONMENT_PRESETS)
    unknown = [e for e in envs if e not in ENVIRONMENT_PRESETS]
    if not envs or unknown:
        raise GeneratorError(
            f"generate_scenario: environments {unknown or envs} must be a non-empty subset of "
            f"{sorted(ENVIRONMENT_PRESETS)}"
        )
    rng = np.random.default_rng(np.random.SeedSequence([GENERATOR_STREAM, int(seed)]))

    rows = int(rng.integers(side[0], side[1] + 1))
    cols = int(rng.integers(side[0], side[1] + 1))
    n_cells = rows * cols
    environment = envs[int(rng.integers(len(envs)))]
    altitude_m = float(5 * rng.integers(12, 29))  # 60..140 m

    slots = rows + cols + 14
    # UAVs that fly in the frame (U + joins) within the exact planner's size cap
    cap_uavs = max_size // (n_cells * slots) if max_size is not None else 10**9
    u_high = max(uavs[0], min(uavs[1], n_cells // 3, cap_uavs))
    n_uav = int(rng.integers(uavs[0], u_high + 1))
    t_max_s = float(10 * round(slots * 200.0 / 24.0 * rng.uniform(0.85, 1.15) / 10))

    # joins and leaves inside the frame
    events: list[dict[str, int]] = []
    n_events = int(rng.integers(0, max_events + 1)) if slots >= 3 else 0
    ev_slots = sorted(int(s) for s in rng.integers(1, slots - 1, size=n_events)) if n_events else []
    active, joins = n_uav, 0
    floor_uavs = max(1, n_uav - 2)
    for s in ev_slots:
        k = int(rng.integers(1, 3))
        if rng.random() < 0.5 or active - k < floor_uavs:
            k = min(k, max(0, n_cells - n_uav - joins), max(0, cap_uavs - n_uav - joins))
            if k == 0:
                continue
            events.append({"slot": s, "join": k})
            active += k
            joins += k
        else:
            events.append({"slot": s, "leave": k})
            active -= k
    max_count = n_uav + joins
    base = Scenario.model_validate(
        {
            "area": {"width_m": cols * CELL_SIZE_M, "height_m": rows * CELL_SIZE_M},
            "grid": {"rows": rows, "cols": cols},
            "uav": {"count": n_uav, "max_count": max_count},
            "strategic": [],
        }
    )
    launch = [r * cols + c for r, c in base.start_cells()]

    # strategic cells and their demand
    n_strat = int(rng.integers(strategic[0], min(strategic[1], n_cells) + 1))
    strat_cells = sorted(int(k) for k in rng.choice(n_cells, size=n_strat, replace=False))
    demands = [int(d) for d in rng.integers(demand[0], demand[1] + 1, size=n_strat)]

    # devices: ordinary ones near each cell centre
    per_cell = rng.integers(1, 5, size=n_cells)
    centres = cell_centers_m(base)  # (n_cells, 2) [x_m, y_m]
    ordinary = [
        centres[k] + rng.uniform(-_NORMAL_HALF_M, _NORMAL_HALF_M, size=(int(per_cell[k]), 2))
        for k in range(n_cells)
    ]

    # unreachable cells: an edge device each, never a strategic or launch cell
    candidates = np.array(
        [k for k in range(n_cells) if k not in set(strat_cells) | set(launch)], dtype=np.int64
    )
    n_bad_max = max(1, n_cells // 8) if unreachable and len(candidates) else 0
    draw: dict[str, Any] = {
        "rows": rows,
        "cols": cols,
        "name": name or f"gen-{int(seed)}",
        "seed": int(seed),
        "environment": environment,
        "altitude_m": altitude_m,
        "n_uav": n_uav,
        "max_count": max_count,
        "slots": slots,
        "t_max_s": t_max_s,
        "events": events,
        "strategic": list(zip(strat_cells, demands, strict=True)),
        "ordinary": ordinary,
    }
    for _ in range(_REDRAWS):
        n_bad = int(rng.integers(0, n_bad_max + 1)) if n_bad_max else 0
        bad = sorted(
            int(k) for k in rng.choice(candidates, size=min(n_bad, len(candidates)), replace=False)
        )
        edge = {
            k: centres[k]
            + rng.choice([-1.0, 1.0], size=2) * rng.uniform(_EDGE_MIN_M, _EDGE_MAX_M, size=2)
            for k in bad
        }
        sc = _assemble(draw, edge)
        if _strategic_reachable(sc, launch):
            return sc
    return _assemble(draw, {})


def _assemble(draw: dict[str, Any], edge: dict[int, np.ndarray]) -> Scenario:
    """The scenario of one draw with the edge devices ``edge`` (cell -> [x_m, y_m]); sets the
    minimum rate so that eq. (6) fails exactly in the edge devices' cells."""
    rows, cols = draw["rows"], draw["cols"]
    positions = [
        p
        for k, pts in enumerate(draw["ordinary"])
        for p in list(pts) + ([edge[k]] if k in edge else [])
    ]
    data: dict[str, Any] = {
        "name": draw["name"],
        "seed": draw["seed"],
        "area": {"width_m": cols * CELL_SIZE_M, "height_m": rows * CELL_SIZE_M},
        "grid": {"rows": rows, "cols": cols},
        "strategic": [{"cell": [k // cols, k % cols], "demand": d} for k, d in draw["strategic"]],
        "devices": {
            "positions_m": [[round(float(x), 3), round(float(y), 3)] for x, y in positions]
        },
        "uav": {
            "count": draw["n_uav"],
            "max_count": draw["max_count"],
            "altitude_m": draw["altitude_m"],
        },
        "channel": {"environment": draw["environment"]},
        "mission": {"slots": draw["slots"], "t_max_s": draw["t_max_s"]},
        "swarm": {"schedule": draw["events"]},
    }
    if edge:
        sc = parse_scenario(data)
        model = SystemModel.from_scenario(sc)
        is_edge = np.zeros(len(positions), dtype=bool)
        i = 0
        for k, pts in enumerate(draw["ordinary"]):
            i += len(pts)
            if k in edge:
                is_edge[i] = True
                i += 1
        worst_ordinary = float(model.device_rate_bps[~is_edge].min())
        best_edge = float(model.device_rate_bps[is_edge].max())
        if not best_edge < worst_ordinary:  # cannot happen for the ranges above; keep it valid
            data["devices"]["positions_m"] = [
                p for p, e in zip(data["devices"]["positions_m"], is_edge, strict=True) if not e
            ]
            return parse_scenario(data)
        data["channel"]["min_rate_bps"] = round(0.5 * (best_edge + worst_ordinary), 3)
    sc = parse_scenario(data)
    if edge:
        got = set(unreachable_cells(SystemModel.from_scenario(sc)))
        want = {(k // cols, k % cols) for k in edge}
        if got != want:  # the rounding of min_rate_bps cannot move it past a rate 1 bps apart
            raise AssertionError(
                f"generator: unreachable cells {sorted(got)} != intended {sorted(want)}"
            )
    return sc


def _strategic_reachable(sc: Scenario, launch: Sequence[int]) -> bool:
    """Every strategic cell is reachable from a launch cell through allowed cells within the
    frame's M slots and within T_max at the slowest cell move."""
    model = SystemModel.from_scenario(sc)
    allowed = model.cell_rate_ok & model.altitude_ok
    hops = _hops_from(launch, allowed, model.rows, model.cols)
    move_s = float(np.max(model.action_travel_s[1:]) + model.cell_data_s.max())
    for k in model.strategic_cells:
        # a strategic launch cell still needs one move out and one back in
        need = 2 if hops[k] == 0 else int(hops[k])
        if hops[k] < 0 or need > sc.mission.slots or need * move_s > sc.mission.t_max_s:
            return False
    return True
