"""The pomo search's repair rounds: the hop table, the demand nudge, the pruning floor, and the
plans they change (only those whose first round leaves demand unmet)."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from planner.base import SwarmState, state_to_core
from planner.baselines.learned import shipped_policy_path
from planner.pomo.net import CellTables, fly, transforms_for, views_of
from planner.pomo.planner import REPAIR_ROUNDS, demand_bias, load_pomo, replicate, search
from sim.config import Scenario
from sim.generator import EVAL_SEED_BASE, generate_scenario
from sim.model import SystemModel


def _bfs(tables: CellTables, src: int) -> list[int]:
    far = [tables.n_cells] * tables.n_cells
    far[src] = 0
    todo = deque([src])
    while todo:
        c = todo.popleft()
        for a in range(1, 5):
            t = int(tables.target[c, a])
            if tables.legal[c, a] and far[t] == tables.n_cells:
                far[t] = far[c] + 1
                todo.append(t)
    return far


@pytest.mark.parametrize("seed", [EVAL_SEED_BASE + 15, EVAL_SEED_BASE + 18, 3])
def test_hops_are_the_breadth_first_distances(seed):
    """Generated layouts with forbidden cells (some cells unreachable: n_cells there)."""
    tables = CellTables(SystemModel.from_scenario(generate_scenario(seed)))
    hops = tables.hops
    for src in range(tables.n_cells):
        assert hops[src].tolist() == _bfs(tables, src)


def test_demand_bias_rewards_a_move_towards_the_demand_left():
    sc = Scenario().with_uavs(4)
    model = SystemModel.from_scenario(sc)
    tables = CellTables(model)
    core = state_to_core(model, SwarmState.initial(sc))
    batch = replicate(core, 0, 4)
    batch.remaining[3] = 0  # env 3: all demand served
    batch.remaining_total[3] = 0
    pos = np.maximum(batch.pos, 0)
    targets = tables.target[pos]
    b = demand_bias(tables, 0.5)(batch, targets)
    assert b.shape == targets.shape and b.dtype == np.float32
    assert np.all(b[1] == 0) and np.all(b[3] == 0)  # odd envs, and an env with no demand left
    hops = tables.hops
    open_ = np.flatnonzero(batch.remaining[0] > 0)
    for u in range(core.U):
        here = hops[pos[0, u], open_].min()
        for a in range(5):
            there = hops[targets[0, u, a], open_].min()
            assert b[0, u, a] == pytest.approx(-0.5 * (there - here))
    assert b[0].max() == pytest.approx(0.5) and b[0].min() == pytest.approx(-0.5)


def _start(sc: Scenario):
    """The shipped policy, the scenario's tables and a core at the frame's start."""
    net, _ = load_pomo(shipped_policy_path("pomo"))
    model = SystemModel.from_scenario(sc)
    return net, model, CellTables(model), state_to_core(model, SwarmState.initial(sc))


def test_a_floor_above_every_return_prunes_all_and_one_below_keeps_the_best():
    net, model, tables, core = _start(Scenario().with_uavs(5))
    views = transforms_for(model.rows, model.cols)
    groups = [(i * 2, (i + 1) * 2, k) for i, k in enumerate(views)]
    out = {}
    for floor in (-np.inf, 1e9, "below"):
        f = out[-np.inf].max() - 1.0 if floor == "below" else floor
        batch = replicate(core, 0, 2 * len(views))
        r = fly(
            net,
            batch,
            tables,
            views=views_of(groups),
            rng=np.random.default_rng(3),
            prune=True,
            floor=f,
        )
        out[floor] = r.returns
    assert np.all(np.isneginf(out[1e9]))
    assert out["below"].max() == pytest.approx(out[-np.inf].max())
    assert int(np.argmax(out["below"])) == int(np.argmax(out[-np.inf]))


def _search(sc: Scenario, repair: bool):
    net, model, tables, core = _start(sc)
    acts, j, flown, rounds = search(
        net, core, tables, samples=None, seed=0, forward=None, repair=repair
    )
    final = state_to_core(model, SwarmState.initial(sc))
    for a in acts:
        if final.done[0]:
            break
        final.step(a[None])
    return acts, j, flown, rounds, int(final.remaining_total[0])


def test_repair_rounds_serve_the_demand_the_first_round_left():
    """gen-1000018 (7x8, 3 UAVs, 14 demand units): the shipped policy's plain search leaves
    2 units unmet (docs/results.md); the repair rounds find a plan that serves more, with a
    higher J, within their bound."""
    sc = generate_scenario(EVAL_SEED_BASE + 18)
    _, j0, n0, r0, unmet0 = _search(sc, repair=False)
    _, j1, n1, r1, unmet1 = _search(sc, repair=True)
    assert r0 == 1 and unmet0 > 0
    assert 1 < r1 <= 1 + REPAIR_ROUNDS and n1 == r1 * n0
    assert unmet1 < unmet0 and j1 > j0


def test_a_first_round_that_serves_all_demand_is_the_plain_plan():
    sc = Scenario().with_uavs(7)
    a0, j0, n0, r0, unmet0 = _search(sc, repair=False)
    a1, j1, n1, r1, unmet1 = _search(sc, repair=True)
    assert unmet0 == 0 and r1 == 1 and n1 == n0
    assert np.array_equal(a0, a1) and j1 == j0
