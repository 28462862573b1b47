"""``exact``: the best plan for the objective J of :mod:`planner.objective`.

Two methods, chosen per state:

1. **Exact dynamic programming** over the joint state of the swarm. Level m holds every distinct
   state reachable after m slots (UAV cells, time and battery used, unmet demand, covered cells)
   with the best return that reaches it; each level expands every state by every joint move of
   the active UAVs in one batched :class:`~sim.core.SwarmBatch` step. Blocked moves are dropped
   (a blocked move ends in the same state as a hover with a penalty, so it is never optimal).
   When no level grows past ``max_states`` the plan is optimal and ``optimal_proven`` is true.
2. Otherwise **OR-Tools routing** (and the greedy plan, whichever has the higher J): one vehicle per UAV from its cell, one optional node per unit of
   unmet strategic demand and per unvisited cell, each with a disjunction penalty equal to what
   skipping it costs in J; arc costs are the J-energy of the shortest grid path; dimensions
   bound the moves (slots left) and the flight time (T_max). Collisions are left to the
   rollout, which waits a slot when a cell is taken. Guided local search within
   ``time_limit_s`` proves nothing: ``optimal_proven`` is false.
"""

from __future__ import annotations

import itertools
import logging
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planner.base import Plan, Planner, SwarmState, register_planner
from sim.core import SwarmBatch

__all__ = ["ExactPlanner", "clone_envs", "solve_dp", "solve_routing"]

log = logging.getLogger(__name__)

def clone_envs(core: SwarmBatch, idx: NDArray[np.int64]) -> SwarmBatch:
    """A new SwarmBatch whose env k is a copy of ``core``'s env ``idx[k]``."""
    return core.clone(idx)


def _keys(core: SwarmBatch) -> list[bytes]:
    parts = [
        core.pos,
        np.round(core.time_used_s, 6),
        np.round(core.battery_j, 3),
        core.remaining,
        core.covered,
        core.done[:, None],
        core.active,
    ]
    rows = np.concatenate([p.astype(np.float64).reshape(core.B, -1) for p in parts], axis=1)
    return [r.tobytes() for r in rows]


def solve_dp(
    core: SwarmBatch, b: int = 0, *, max_states: int = 200_000
) -> tuple[list[NDArray[np.int64]], float] | None:
    """Optimal joint moves from env ``b``'s state to the end of its frame, and their return;
    ``None`` when a level would hold more than ``max_states`` states."""
    level = clone_envs(core, np.array([b]))
    value = np.zeros(1)
    history: list[
        tuple[NDArray[np.int64], NDArray[np.int64]]
    ] = []  # per level: parent, joint action
    U = core.U
    while not level.done.all():
        act_u = [u for u in range(U) if level.active[:, u].any()]
        joint = np.array(list(itertools.product(range(5), repeat=len(act_u))), dtype=np.int64)
        n, J = level.B, len(joint)
        if n * J > 4 * max_states:
            return None
        parent = np.repeat(np.arange(n), J)
        child = clone_envs(level, parent)
        acts = np.zeros((n * J, U), dtype=np.int64)
        acts[:, act_u] = np.tile(joint, (n, 1))
        # envs already done keep one child with all-hover
        done = level.done[parent]
        keep = ~done | (np.tile(np.arange(J), n) == 0)
        acts[done] = 0
        before = child.blocked_count.sum(axis=1)
        r, res = child.step(acts)
        gain = r.sum(axis=1)
        legal = keep & (child.blocked_count.sum(axis=1) == before)
        cand = np.flatnonzero(legal)
        val = value[parent[cand]] + gain[cand]
        best: dict[bytes, int] = {}
        keys = _keys(clone_envs(child, cand))
        for k, key in enumerate(keys):
            j = best.get(key)
            if j is None or val[k] > val[j] + 1e-12:
                best[key] = k
        sel = np.array(sorted(best.values()), dtype=np.int64)
        if len(sel) > max_states:
            return None
        chosen = cand[sel]
        history.append((parent[chosen], acts[chosen]))
        level = clone_envs(child, chosen)
        value = val[sel]
    k = int(np.argmax(value))
    best_value = float(value[k])
    seq: list[NDArray[np.int64]] = []
    for parent, acts in reversed(history):
        seq.append(acts[k])
        k = int(parent[k])
    return seq[::-1], best_value


def _shortest_moves(model, a: int, b: int) -> list[int]:
    """Actions of a shortest path from cell a to b (rows first); a == b: out and back in."""
    cols = model.cols
    ra, ca = divmod(a, cols)
    rb, cb = divmod(b, cols)
    if a == b:
        for x, y in ((1, 2), (2, 1), (3, 4), (4, 3)):
            if model.move_target[a, x] >= 0:
                return [x, y]
        return []
    moves = [2 if rb > ra else 1] * abs(rb - ra) + [3 if cb > ca else 4] * abs(cb - ca)
    return moves


def solve_routing(
    core: SwarmBatch, b: int = 0, *, time_limit_s: float = 2.0
) -> dict[int, list[int]]:
    """OR-Tools routes: UAV -> list of target cells in visiting order (see the module docstring)."""
    from ortools.constraint_solver import pywrapcp, routing_enums_pb2

    m = core.model
    w = core.w
    uavs = [int(u) for u in np.flatnonzero(core.active[b])]
    if not uavs:
        return {}
    scale = 1000
    e_mean = float(
        np.mean(m.move_energy_j(np.ones(m.n_cells, dtype=np.int64), np.arange(m.n_cells)))
    )
    move_cost = w.energy * e_mean / m.energy_ref_j
    nodes: list[int] = []  # cell of each visit node
    prize: list[float] = []
    rem = core.remaining[b]
    total = int(core.demand[b].sum())
    for c in np.flatnonzero(rem > 0):
        for _ in range(int(rem[c])):
            nodes.append(int(c))
            prize.append(w.unmet_demand + w.strategic * (1.0 / max(total, 1)) + 1.0)
    for c in np.flatnonzero(~core.covered[b] & ~core.strategic[b]):
        nodes.append(int(c))
        prize.append(w.coverage)
    starts = [int(core.pos[b, u]) for u in uavs]
    n_v = len(uavs)
    # node layout: 0..n_v-1 starts, n_v..n_v+len(nodes)-1 visits, last: common end
    cells = starts + nodes
    end = len(cells)
    n_nodes = end + 1
    manager = pywrapcp.RoutingIndexManager(n_nodes, n_v, list(range(n_v)), [end] * n_v)
    routing = pywrapcp.RoutingModel(manager)

    def dist(i: int, j: int) -> int:
        if j == end or i == end:
            return 0
        a, c = cells[i], cells[j]
        if a == c:
            return 0 if j < n_v else 2
        cols = m.cols
        return abs(a // cols - c // cols) + abs(a % cols - c % cols)

    D = [[dist(i, j) for j in range(n_nodes)] for i in range(n_nodes)]
    travel_s = float(np.mean(m.action_travel_s[1:]))
    data_s = float(np.mean(m.cell_data_s))
    cost_cb = routing.RegisterTransitCallback(
        lambda fi, ti: int(scale * move_cost * D[manager.IndexToNode(fi)][manager.IndexToNode(ti)])
    )
    routing.SetArcCostEvaluatorOfAllVehicles(cost_cb)
    moves_cb = routing.RegisterTransitCallback(
        lambda fi, ti: D[manager.IndexToNode(fi)][manager.IndexToNode(ti)]
    )
    slots_left = int(core.M - core.slot[b])
    routing.AddDimension(moves_cb, 0, slots_left, True, "moves")
    time_cb = routing.RegisterTransitCallback(
        lambda fi, ti: int(
            10 * (travel_s + data_s) * D[manager.IndexToNode(fi)][manager.IndexToNode(ti)]
        )
    )
    caps = [max(int(10 * (core.t_max_s - core.time_used_s[b, u])), 0) for u in uavs]
    routing.AddDimensionWithVehicleCapacity(time_cb, 0, caps, True, "time")
    for k in range(len(nodes)):
        routing.AddDisjunction([manager.NodeToIndex(n_v + k)], int(scale * prize[k]))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    )
    params.time_limit.FromMilliseconds(int(1000 * time_limit_s))
    sol = routing.SolveWithParameters(params)
    routes: dict[int, list[int]] = {u: [] for u in uavs}
    if sol is None:
        return routes
    for v, u in enumerate(uavs):
        idx = routing.Start(v)
        idx = sol.Value(routing.NextVar(idx))
        while not routing.IsEnd(idx):
            routes[u].append(cells[manager.IndexToNode(idx)])
            idx = sol.Value(routing.NextVar(idx))
    return routes


def _simulate(core: SwarmBatch, act_fn) -> tuple[list[NDArray[np.int64]], float]:
    """Fly the one-env ``core`` to the end of its frame; the joint moves and the return J."""
    seq: list[NDArray[np.int64]] = []
    ret = 0.0
    while not core.done[0]:
        a = act_fn(core)
        seq.append(np.asarray(a[0]).copy())
        r, res = core.step(a)
        ret += float(r.sum())
    return seq, ret


def _follow_routes(core: SwarmBatch, routes: dict[int, list[int]]) -> NDArray[np.int64]:
    """Next move of each UAV along its route (``routes`` is consumed); waits when the next
    cell is taken."""
    out = np.zeros((core.B, core.U), dtype=np.int64)
    occ = {int(p) for p in core.pos[0] if p >= 0}
    mask = core.action_mask()[0]
    for u, route in routes.items():
        p = int(core.pos[0, u])
        occ.discard(p)
        a = 0
        while route and not _shortest_moves(core.model, p, route[0]):
            route.pop(0)
        if route:
            moves = _shortest_moves(core.model, p, route[0])
            a = moves[0]
            t = int(core.model.move_target[p, a])
            if not mask[u, a] or t in occ:
                a = 0
            elif len(moves) == 1:
                route.pop(0)
        out[0, u] = a
        occ.add(int(core.model.move_target[p, a]) if a else p)
    return out


@register_planner("exact")
class ExactPlanner(Planner):
    """The optimal plan when the exact search fits ``max_states``, else OR-Tools routing.

    :param max_states: largest DP level before falling back to routing.
    :param time_limit_s: OR-Tools search time.
    """

    def __init__(
        self, scenario, max_states: int = 200_000, time_limit_s: float = 2.0, **kwargs: Any
    ) -> None:
        super().__init__(scenario)
        self.max_states = max_states
        self.time_limit_s = time_limit_s
        self.last_method = ""
        self.optimal_proven = False

    def begin_frame(self, core: SwarmBatch) -> None:
        self._seq: list[list[NDArray[np.int64]]] = []
        self._start_slot = core.slot.copy()
        proven = True
        self.value = []
        for b in range(core.B):
            sol = solve_dp(core, b, max_states=self.max_states)
            if sol is not None:
                self._seq.append(sol[0])
                self.value.append(sol[1])
                self.last_method = "dp"
                continue
            proven = False
            # no proof: the best of the routing solution and the greedy plan, both simulated
            routes = solve_routing(core, b, time_limit_s=self.time_limit_s)
            cands = {
                "ortools": _simulate(
                    clone_envs(core, np.array([b])), lambda c, r=routes: _follow_routes(c, r)
                ),
            }
            from planner.classical import GreedyPlanner

            greedy = GreedyPlanner(self.scenario)
            cands["greedy"] = _simulate(clone_envs(core, np.array([b])), greedy.actions)
            method = max(cands, key=lambda k: cands[k][1])
            self._seq.append(cands[method][0])
            self.value.append(cands[method][1])
            self.last_method = "ortools" if method == "ortools" else "ortools+greedy"
        self.optimal_proven = proven

    def actions(self, core: SwarmBatch) -> NDArray[np.int64]:
        if not hasattr(self, "_seq") or len(self._seq) != core.B:
            self.begin_frame(core)
        out = np.zeros((core.B, core.U), dtype=np.int64)
        for b in range(core.B):
            k = int(core.slot[b] - self._start_slot[b])
            if k < len(self._seq[b]):
                out[b] = self._seq[b][k]
        return out

    def plan(self, state: SwarmState | None = None) -> Plan:
        plan = super().plan(state)
        plan.extra["optimal_proven"] = self.optimal_proven
        plan.extra["solve_ms"] = self.solve_ms
        plan.extra["method"] = self.last_method
        return plan
