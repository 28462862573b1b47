"""Grid moves shared by the model, the environments, the emulator and the bridge.

Local frame: x east, y north, metres, origin at the south-west corner of the area. Row 0 is
the *north* edge, col 0 the west edge, so a plan printed as a matrix reads like a map.
Cells are numbered row-major: ``index = row * cols + col``. The geometry itself (cell <->
metres <-> WGS84, the area polygon) lives in :mod:`sim.geo`; this module keeps the moves and
re-exports the cell centres under their old name.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

from sim.config import Scenario
from sim.geo import cell_centers_local_m, local_to_cell

__all__ = [
    "Action",
    "N_ACTIONS",
    "cell_index",
    "cell_rowcol",
    "cell_centers_m",
    "move_table",
    "hop_distances",
    "action_distance_m",
    "device_positions_m",
    "device_cells",
    "manhattan",
]


class Action(IntEnum):
    """A UAV's move in one time slot."""

    HOVER = 0
    NORTH = 1
    SOUTH = 2
    EAST = 3
    WEST = 4


N_ACTIONS = len(Action)
#: (d_row, d_col) of each action
ACTION_DELTAS = np.array([[0, 0], [-1, 0], [1, 0], [0, 1], [0, -1]], dtype=np.int64)


def cell_index(row: int | NDArray, col: int | NDArray, cols: int) -> int | NDArray:
    return row * cols + col


def cell_rowcol(index: int | NDArray, cols: int) -> tuple:
    return index // cols, index % cols


def cell_centers_m(scenario: Scenario) -> NDArray[np.float64]:
    """Centre of every cell, shape ``(n_cells, 2)`` as ``[x_m, y_m]`` (:mod:`sim.geo`)."""
    return cell_centers_local_m(scenario)


def move_table(rows: int, cols: int) -> NDArray[np.int64]:
    """Target cell of each (cell, action), shape ``(n_cells, 5)``; -1 where the move leaves the grid."""
    r, c = np.divmod(np.arange(rows * cols), cols)
    nr = r[:, None] + ACTION_DELTAS[None, :, 0]
    nc = c[:, None] + ACTION_DELTAS[None, :, 1]
    inside = (nr >= 0) & (nr < rows) & (nc >= 0) & (nc < cols)
    return np.where(inside, nr * cols + nc, -1)


def hop_distances(
    move_target: NDArray[np.int64], enter_ok: NDArray[np.bool_], starts: list[list[int]]
) -> NDArray[np.int64]:
    """``(len(starts), n_cells)``: the fewest moves from any cell of ``starts[i]`` to each cell,
    entering only ``enter_ok`` cells (a start is at 0 whatever its cell); -1 where none leads.
    Breadth-first over ``move_target`` (:func:`move_table`), every row at once."""
    n = move_target.shape[0]
    far = np.full((len(starts), n), -1, dtype=np.int64)
    frontier = np.zeros((len(starts), n), dtype=bool)
    for i, cells in enumerate(starts):
        frontier[i, list(cells)] = True
    reached = frontier.copy()
    far[reached] = 0
    moves = []
    for a in range(1, N_ACTIONS):
        t = move_target[:, a]
        src = np.flatnonzero((t >= 0) & enter_ok[np.maximum(t, 0)])
        moves.append((src, t[src]))  # one direction: distinct sources, distinct targets
    for d in range(1, n):
        nxt = np.zeros_like(frontier)
        for src, dst in moves:
            nxt[:, dst] |= frontier[:, src]
        nxt &= ~reached
        if not nxt.any():
            break
        far[nxt] = d
        reached |= nxt
        frontier = nxt
    return far


def action_distance_m(scenario: Scenario) -> NDArray[np.float64]:
    """Distance flown by each action, shape ``(5,)``: 0 for hover, a cell's height or width."""
    ch, cw = scenario.cell_size_m
    return np.array([0.0, ch, ch, cw, cw])


def device_positions_m(scenario: Scenario) -> NDArray[np.float64]:
    """IoT device positions ``(n_devices, 2)``: the explicit list, or ``devices.per_cell`` placed
    uniformly at random inside each cell from ``scenario.seed`` (row-major cell order)."""
    if scenario.devices.positions_m is not None:
        return np.asarray(scenario.devices.positions_m, dtype=float).reshape(-1, 2)
    k = scenario.devices.per_cell
    rng = np.random.default_rng(scenario.seed)
    ch, cw = scenario.cell_size_m
    centers = cell_centers_m(scenario)
    offsets = rng.uniform(-0.5, 0.5, size=(len(centers), k, 2)) * np.array([cw, ch])
    return (centers[:, None, :] + offsets).reshape(-1, 2)


def device_cells(scenario: Scenario, positions_m: NDArray[np.float64]) -> NDArray[np.int64]:
    """Cell index of each device, shape ``(n_devices,)`` (edges belong to the cell north/east;
    positions off the area are clipped to the nearest edge cell)."""
    row, col = local_to_cell(positions_m[:, 0], positions_m[:, 1], scenario=scenario, clip=True)
    return row * scenario.grid.cols + col


def manhattan(a: NDArray, b: NDArray, cols: int) -> NDArray[np.int64]:
    """Grid moves between cell indices ``a`` and ``b`` (broadcasting)."""
    ar, ac = np.divmod(np.asarray(a), cols)
    br, bc = np.divmod(np.asarray(b), cols)
    return np.abs(ar - br) + np.abs(ac - bc)
