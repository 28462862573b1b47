"""Classical baselines: ``greedy`` (nearest unmet demand) and ``lawnmower`` (boustrophedon).

Both decide in the core's order of resolution: UAVs act in index order, and each UAV avoids the
cells that the UAVs before it have just entered and the cells the UAVs after it still hold, so
neither planner ever produces a collision. A move is legal by :meth:`SwarmBatch.action_mask`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from planner.base import Planner, register_planner
from sim.core import SwarmBatch

__all__ = ["GreedyPlanner", "LawnmowerPlanner", "snake_order"]


def _dist(model, a: int, b: int) -> int:
    c = model.cols
    return abs(a // c - b // c) + abs(a % c - b % c)


def _step_towards(
    core: SwarmBatch, b: int, u: int, target: int, occ: set[int], mask: NDArray[np.bool_]
) -> int:
    """The legal action of UAV u in env b that brings it closest to ``target`` (0: hover).

    A target equal to the UAV's own cell needs a visit, so the UAV steps out (it re-enters next
    slot); ties are broken by the lowest action index, which makes the planner deterministic.
    """
    m = core.model
    p = int(core.pos[b, u])
    best_a, best_d = 0, _dist(m, p, target) if target != p else 10**9
    for a in range(1, 5):
        t = int(m.move_target[p, a])
        if t < 0 or not mask[a] or t in occ:
            continue
        d = _dist(m, t, target) if target != p else 1
        if d < best_d:
            best_a, best_d = a, d
    return best_a


@register_planner("greedy")
class GreedyPlanner(Planner):
    """Each UAV heads for the nearest cell with unmet strategic demand that no earlier UAV has
    claimed this slot; when no demand is left, for the nearest unvisited cell; else it hovers."""

    deterministic = True

    def actions(self, core: SwarmBatch) -> NDArray[np.int64]:
        out = np.zeros((core.B, core.U), dtype=np.int64)
        mask = core.action_mask()
        m = core.model
        for b in range(core.B):
            if core.done[b]:
                continue
            occ = {int(p) for p in core.pos[b] if p >= 0}
            claimed: set[int] = set()
            demand_cells = [int(c) for c in np.flatnonzero(core.remaining[b] > 0)]
            open_cells = [int(c) for c in np.flatnonzero(~core.covered[b])]
            for u in np.flatnonzero(core.active[b]):
                p = int(core.pos[b, u])
                occ.discard(p)
                target = -1
                for pool in (demand_cells, open_cells):
                    cands = [c for c in pool if c not in claimed]
                    if cands:
                        # a visit to one's own cell takes two moves (out and back in)
                        target = min(cands, key=lambda c: (_dist(m, p, c) if c != p else 2, c))
                        break
                a = 0
                if target >= 0:
                    claimed.add(target)
                    a = _step_towards(core, b, int(u), target, occ, mask[b, u])
                out[b, u] = a
                t = int(m.move_target[p, a]) if a else p
                occ.add(t)
        return out


def snake_order(rows: int, cols: int) -> list[int]:
    """Boustrophedon order of the cells: row 0 west to east, row 1 east to west, ..."""
    order: list[int] = []
    for r in range(rows):
        cs = range(cols) if r % 2 == 0 else range(cols - 1, -1, -1)
        order.extend(r * cols + c for c in cs)
    return order


@register_planner("lawnmower")
class LawnmowerPlanner(Planner):
    """Boustrophedon sweep: the snake order of the cells is cut into one contiguous strip per
    active UAV; each UAV flies to the start of its strip and sweeps it back and forth."""

    deterministic = True

    def begin_frame(self, core: SwarmBatch) -> None:
        self._routes: dict[tuple[int, int], list[int]] = {}
        self._next: dict[tuple[int, int], int] = {}

    def _route(self, core: SwarmBatch, b: int, u: int) -> list[int]:
        key = (b, u)
        if key not in self._routes:
            order = snake_order(core.model.rows, core.model.cols)
            act = [int(k) for k in np.flatnonzero(core.active[b])]
            k = act.index(u) if u in act else 0
            strips = np.array_split(np.array(order), max(len(act), 1))
            strip = [int(c) for c in strips[k]]
            self._routes[key] = strip + strip[::-1][1:-1] if len(strip) > 2 else strip
            self._next[key] = 0
        return self._routes[key]

    def actions(self, core: SwarmBatch) -> NDArray[np.int64]:
        if not hasattr(self, "_routes"):
            self.begin_frame(core)
        out = np.zeros((core.B, core.U), dtype=np.int64)
        mask = core.action_mask()
        m = core.model
        for b in range(core.B):
            if core.done[b]:
                continue
            occ = {int(p) for p in core.pos[b] if p >= 0}
            for u in (int(k) for k in np.flatnonzero(core.active[b])):
                p = int(core.pos[b, u])
                occ.discard(p)
                route = self._route(core, b, u)
                i = self._next[(b, u)]
                if route[i % len(route)] == p and core.covered[b, p]:
                    i += 1
                    self._next[(b, u)] = i
                target = route[i % len(route)]
                a = (
                    _step_towards(core, b, u, target, occ, mask[b, u])
                    if len(route) > 1 or target != p
                    else 0
                )
                out[b, u] = a
                occ.add(int(m.move_target[p, a]) if a else p)
        return out
