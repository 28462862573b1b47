"""The search's compiled forward pass (planner.pomo.fused) computes the torch one: the same
logits to float rounding, the same rollouts and plans."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import planner.pomo.fused as pf
from planner.base import get_planner
from planner.baselines.learned import shipped_policy_path
from planner.pomo.fused import FusedForward, tap_table
from planner.pomo.net import (
    N_PLANES,
    CellTables,
    PomoNet,
    fly,
    logits_sym,
    transforms_for,
    views_of,
)
from planner.pomo.planner import load_pomo
from sim.config import Scenario
from sim.core import SwarmBatch
from sim.generator import EVAL_SEED_BASE, generate_scenario
from sim.model import SystemModel


def _inputs(rows: int, cols: int, n: int, U: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    ks = transforms_for(rows, cols)
    views = torch.tensor([ks[i % len(ks)] for i in range(n)])
    x = torch.rand(n, N_PLANES, rows, cols, generator=gen)
    pos = torch.randint(0, rows * cols, (n, U), generator=gen)
    tgt = torch.randint(0, rows * cols, (n, U, 5), generator=gen)
    uav_f = torch.randn(n, U, 3, generator=gen)
    act_f = torch.randn(n, U, 5, 5, generator=gen)
    return x, pos, tgt, uav_f, act_f, views


@pytest.mark.parametrize(
    ("rows", "cols", "n", "layers"),
    [(5, 5, 16, 4), (5, 5, 3, 5), (4, 7, 8, 4), (9, 3, 4, 4), (12, 12, 6, 4), (1, 1, 2, 2)],
)
@pytest.mark.parametrize("gemm", [True, False])
def test_fused_logits_are_the_torch_ones(monkeypatch, rows, cols, n, layers, gemm):
    """Every view, dilations inside and past the grid: the logits of logits_sym to float32
    rounding (the compiled path), or exactly (past GEMM_MAX_ROWS, where logits_sym runs)."""
    monkeypatch.setattr(pf, "GEMM_MAX_ROWS", 10**9 if gemm else 0)
    torch.manual_seed(rows * 100 + cols)
    net = PomoNet(16, layers, 12).eval().inference_layout()
    x, pos, tgt, uav_f, act_f, views = _inputs(rows, cols, n, 3, seed=n)
    with torch.inference_mode():
        want = logits_sym(net, x, pos, tgt, uav_f, act_f, views).numpy()
    got = FusedForward(net, rows, cols).logits(
        x.numpy(), pos.numpy(), tgt.numpy(), uav_f.numpy(), act_f.numpy(), views.numpy()
    )
    assert got.shape == want.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    if not gemm:
        np.testing.assert_array_equal(got, want)
    assert np.abs(want).max() > 0.01  # not a vacuous comparison


def test_tap_table_reads_the_dilated_neighbours():
    t = tap_table(3, 4, 2)  # cell (1, 1) = 5: taps at rows -1, 1, 3 and cols -1, 1, 3
    assert t[5].tolist() == [-1, -1, -1, -1, 5, 7, -1, -1, -1]
    assert t[0].tolist() == [-1, -1, -1, -1, 0, 2, -1, 8, 10]


def test_fly_with_the_fused_forward_flies_the_same_rollouts():
    """The shipped policy's sampled rollouts on a generated layout (joins, leaves, forbidden
    cells): the same moves and returns with either forward pass."""
    net, _ = load_pomo(shipped_policy_path("pomo"))
    sc = generate_scenario(EVAL_SEED_BASE + 4)
    model = SystemModel.from_scenario(sc)
    tables = CellTables(model)
    ks = transforms_for(model.rows, model.cols)
    groups = [(2 * i, 2 * i + 2, k) for i, k in enumerate(ks)]
    fused = FusedForward(net, model.rows, model.cols)
    out = []
    for forward in (None, fused.logits):
        core = SwarmBatch(model, 2 * len(ks))
        core.reset([5 + i for i in range(core.B)])
        r = fly(
            net,
            core,
            tables,
            views=views_of(groups),
            rng=np.random.default_rng(2),
            prune=True,
            forward=forward,
        )
        out.append(r)
    np.testing.assert_array_equal(out[0].actions, out[1].actions)
    np.testing.assert_array_equal(out[0].returns, out[1].returns)
    assert np.isfinite(out[0].returns).sum() >= 1


def test_fly_refuses_the_fused_forward_when_recording():
    net = PomoNet(4, 1, 4)
    sc = Scenario().with_uavs(3)
    model = SystemModel.from_scenario(sc)
    core = SwarmBatch(model, 1)
    core.reset()
    fused = FusedForward(net, model.rows, model.cols)
    with pytest.raises(ValueError, match="record=True"):
        fly(
            net,
            core,
            CellTables(model),
            views=torch.zeros(1, dtype=torch.long),
            rng=None,
            record=True,
            forward=fused.logits,
        )


def _random_events() -> Scenario:
    d = Scenario().with_uavs(5).model_dump()
    d["swarm"]["join_prob"] = 0.2
    d["swarm"]["leave_prob"] = 0.1
    return Scenario.model_validate(d)


@pytest.mark.parametrize("case", ["paper7", "paper4", "gen8", "gen2", "gen9", "random-events"])
def test_the_plan_is_the_one_of_the_torch_forward(case):
    """The shipped policy's plan with the compiled forward pass and with torch's: the same
    routes and predicted metrics (the search keeps the same rollout). The generated 6x8 and
    7x9 cases fly 2 rollouts per view, so that their tables stay within GEMM_MAX_ROWS."""
    if case.startswith("paper"):
        sc = Scenario().with_uavs(int(case[5:]))
    elif case == "random-events":
        sc = _random_events()
    else:
        sc = generate_scenario(EVAL_SEED_BASE + int(case[3:]))
    samples = 1 if case in ("gen2", "gen9") else None
    planner = get_planner("pomo", sc, samples=samples)
    assert planner.forward is not None
    got = planner.plan()
    n_rows = planner.n_rollouts // planner.n_rounds * sc.grid.rows * sc.grid.cols
    assert n_rows <= pf.GEMM_MAX_ROWS  # the compiled path ran (each round flies one batch)
    planner.forward = None
    want = planner.plan()
    assert got.uavs == want.uavs
    assert got.predicted == want.predicted
    assert sum(len(u.cells) for u in got.uavs) > len(got.uavs)  # the UAVs moved


def test_fused_forward_refuses_inconsistent_inputs():
    """The compiled kernels index without bounds checks: bad shapes or indices are refused."""
    net = PomoNet(4, 2, 4).eval()
    ff = FusedForward(net, 5, 5)
    x, pos, tgt, uav_f, act_f, views = (t.numpy() for t in _inputs(5, 5, 2, 3, seed=0))
    with pytest.raises(ValueError, match="shapes"):
        ff.logits(x, pos, tgt[:1], uav_f, act_f, views)
    with pytest.raises(ValueError, match="out of range"):
        ff.logits(x, pos + 25, tgt, uav_f, act_f, views)
    with pytest.raises(ValueError, match="out of range"):
        ff.logits(x, pos, tgt, uav_f, act_f, views + 8)
