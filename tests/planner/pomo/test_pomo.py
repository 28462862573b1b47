"""The ``pomo`` planner: any grid, no blocked move, determinism, mid-frame replans, the shipped
policy, the trainer's seed policy and an end-to-end tiny training run."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from planner.base import SwarmState, get_planner, state_to_core
from planner.baselines.learned import shipped_policy_path
from planner.configs import PomoConfig
from planner.pomo.net import (
    N_PLANES,
    CellTables,
    PomoNet,
    _apply,
    _invert,
    fly,
    transforms_for,
    views_of,
)
from planner.pomo.planner import PlanSizeError, PomoPlanner, samples_per_view, save_pomo
from sim.config import Scenario, parse_scenario
from sim.core import SwarmBatch
from sim.generator import EVAL_SEED_BASE, ReservedSeedError, generate_scenario
from sim.model import SystemModel

from ..helpers import assert_legal


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory) -> str:
    """An untrained small policy (the tests of shapes and legality need no training)."""
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("pomo") / "tiny.pt"
    save_pomo(path, PomoNet(channels=8, layers=2, head_hidden=8), config={})
    return str(path)


def _grid(rows: int, cols: int, n_uav: int) -> Scenario:
    d = Scenario().model_dump()
    d["grid"] = {"rows": rows, "cols": cols}
    d["area"] = {"width_m": 88.0 * cols, "height_m": 88.0 * rows}
    d["strategic"] = [{"cell": [0, cols - 1], "demand": 2}, {"cell": [rows // 2, 0], "demand": 1}]
    d["uav"]["count"] = n_uav
    d["uav"]["max_count"] = n_uav
    d["mission"]["slots"] = rows + cols + 14
    return parse_scenario(d)


def _replay_j(planner: PomoPlanner, sc: Scenario, state: SwarmState) -> tuple[float, SwarmBatch]:
    """Fly the planner's moves in a fresh core: its J and the final core."""
    core = state_to_core(planner.model, state)
    planner.begin_frame(core)
    ret = 0.0
    while not core.done[0]:
        r, _ = core.step(planner.actions(core))
        ret += float(r.sum())
    return ret, core


@pytest.mark.parametrize(("rows", "cols", "n_uav"), [(4, 4, 3), (5, 7, 5), (9, 6, 8), (12, 12, 12)])
def test_any_grid_and_swarm_size(tiny_policy, rows, cols, n_uav):
    sc = _grid(rows, cols, n_uav)
    planner = get_planner("pomo", sc, policy_path=tiny_policy, samples=1)
    plan = planner.plan()
    assert plan.grid == (rows, cols) and plan.n_uav == n_uav
    assert_legal(plan)
    j, core = _replay_j(planner, sc, SwarmState.initial(sc))
    assert core.blocked_count.sum() == 0
    assert j == pytest.approx(plan.extra["predicted_return"])


def test_no_blocked_move_when_sampling_on_generated_layouts(tiny_policy):
    """Sampled rollouts on generated layouts (forbidden cells, joins, leaves, tight T_max)."""
    from planner.pomo.planner import load_pomo

    net, _ = load_pomo(tiny_policy)
    rng = np.random.default_rng(0)
    for seed in (3, 7, 11, 19):
        sc = generate_scenario(seed)
        model = SystemModel.from_scenario(sc)
        core = SwarmBatch(model, 16)
        core.reset()
        views = transforms_for(model.rows, model.cols)
        groups = [(i * 4, (i + 1) * 4, k) for i, k in enumerate(views[:4])]
        r = fly(net, core, CellTables(model), views=views_of(groups), rng=rng)
        assert core.blocked_count.sum() == 0, seed
        assert r.returns.shape == (16,)
        assert np.allclose(r.slot_rewards.sum(0), r.returns)


def test_same_seed_same_plan(tiny_policy):
    sc = Scenario().with_uavs(5)
    a = get_planner("pomo", sc, policy_path=tiny_policy, seed=3).plan()
    b = get_planner("pomo", sc, policy_path=tiny_policy, seed=3).plan()
    assert a.uavs == b.uavs and a.predicted == b.predicted


@pytest.mark.parametrize("k", range(8))
def test_symmetries_invert(k):
    x = torch.arange(2 * 3 * 5 * 5, dtype=torch.float32).reshape(2, 3, 5, 5)
    assert torch.equal(_invert(_apply(x, k), k), x)
    assert transforms_for(4, 6) == [0, 2, 4, 6]


def test_replan_mid_frame_after_a_leave_and_a_join(tiny_policy):
    sc = Scenario().with_uavs(4)
    common = {
        "slot": 9,
        "remaining_demand": {(1, 3): 1, (2, 0): 0, (4, 3): 2},
        "visited": frozenset({(4, 0), (4, 1), (3, 1), (2, 0), (1, 3), (2, 3)}),
    }
    after_leave = SwarmState(
        cells={0: (2, 0), 1: (3, 1), 3: (1, 3)},
        time_used_s={0: 80.0, 1: 70.0, 3: 85.0},
        **common,
    )
    after_join = SwarmState(
        cells={0: (2, 0), 1: (3, 1), 3: (1, 3), 4: (4, 0)},
        time_used_s={0: 80.0, 1: 70.0, 3: 85.0, 4: 0.0},
        **common,
    )
    for state in (after_leave, after_join):
        planner = get_planner("pomo", sc, policy_path=tiny_policy)
        plan = planner.plan(state)
        assert_legal(plan)
        assert {u.id for u in plan.uavs} == set(state.cells)
        for u in plan.uavs:
            assert u.cells[0] == state.cells[u.id]
            assert len(u.cells) <= sc.mission.slots - state.slot + 1
        j, core = _replay_j(planner, sc, state)
        assert core.blocked_count.sum() == 0
        assert j == pytest.approx(plan.extra["predicted_return"])


def test_size_bound_is_a_typed_error(tiny_policy):
    with pytest.raises(PlanSizeError, match="grid: 17x17"):
        PomoPlanner(_grid(17, 17, 3), policy_path=tiny_policy)
    with pytest.raises(PlanSizeError, match="samples"):
        PomoPlanner(Scenario(), policy_path=tiny_policy, samples=-1)
    assert samples_per_view(8, 25, 7, 24) == 1 and samples_per_view(8, 144, 12, 38) == 5
    assert samples_per_view(4, 20, 3, 20) == 3  # at least 16 rollouts


def test_shipped_policy_is_small_and_beats_a_random_policy(tiny_policy):
    path = shipped_policy_path("pomo")
    assert path.exists() and path.stat().st_size < 2 * 1024 * 1024
    sc = Scenario().with_uavs(4)
    state = SwarmState.initial(sc)
    j_shipped, _ = _replay_j(get_planner("pomo", sc, samples=0), sc, state)
    j_random, _ = _replay_j(get_planner("pomo", sc, policy_path=tiny_policy, samples=0), sc, state)
    assert j_shipped > j_random  # greedy decodes only: the policy itself, no search
    _, core = _replay_j(get_planner("pomo", sc, samples=3), sc, state)
    assert core.metrics()["demand_satisfaction"][0] == 1.0


def test_trainer_refuses_a_reserved_seed(tmp_path):
    from planner.pomo.train import train_pomo

    with pytest.raises(ReservedSeedError):
        train_pomo(Scenario(), PomoConfig(first_instance_seed=EVAL_SEED_BASE), out=tmp_path)
    with pytest.raises(ReservedSeedError):  # the run's last instance would reach them
        train_pomo(
            Scenario(),
            PomoConfig(first_instance_seed=EVAL_SEED_BASE - 10, episodes=5, instances=4),
            out=tmp_path,
        )


def test_train_cli_end_to_end(tmp_path, capsys):
    """``swarmplan train --algo pomo`` through planner.cli's own parser (api.cli only wraps it)."""
    import argparse

    from planner.cli import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "train", "--algo", "pomo", "--episodes", "2", "--instances", "2", "--rollouts", "4",
            "--max-side", "5", "--channels", "8", "--layers", "2", "--head-hidden", "8",
            "--out", str(tmp_path), "--no-progress",
        ]
    )  # fmt: skip
    assert args.func(args) == 0
    assert "samples in" in capsys.readouterr().out
    runs = list(tmp_path.glob("paper__pomo__0__*"))
    assert len(runs) == 1 and (runs[0] / "policy.pt").exists()
    assert len((runs[0] / "metrics.csv").read_text().splitlines()) == 3
    plan = get_planner("pomo", Scenario(), policy_path=runs[0] / "policy.pt", samples=1).plan()
    assert_legal(plan)


def test_trunk_sym_is_the_trunk_on_the_rotated_map():
    from planner.pomo.net import trunk_sym

    torch.manual_seed(0)
    net = PomoNet(channels=4, layers=2, head_hidden=4)
    x = torch.randn(8, 9, 5, 5)
    groups = [(i, i + 1, k) for i, k in enumerate(range(8))]
    with torch.no_grad():
        got = trunk_sym(net, x, views_of(groups))
        for i, k in enumerate(range(8)):
            want = _invert(net.trunk(_apply(x[i : i + 1], k)), k)
            assert torch.allclose(got[i : i + 1], want, atol=1e-6)


@pytest.mark.parametrize("case", ["paper7", "gen3", "gen11"])
def test_pruning_keeps_the_best_rollout(case):
    """The shipped policy's search with and without the bound: same best return."""
    from planner.pomo.planner import load_pomo, replicate

    sc = Scenario().with_uavs(7) if case == "paper7" else generate_scenario(int(case[3:]))
    net, _ = load_pomo(shipped_policy_path("pomo"))
    model = SystemModel.from_scenario(sc)
    tables = CellTables(model)
    core = state_to_core(model, SwarmState.initial(sc))
    views = transforms_for(model.rows, model.cols)
    groups = [(i * 3, (i + 1) * 3, k) for i, k in enumerate(views)]
    out = []
    for prune in (False, True):
        batch = replicate(core, 0, 3 * len(views))
        r = fly(
            net, batch, tables, views=views_of(groups), rng=np.random.default_rng(1), prune=prune
        )
        out.append(r.returns)
    assert out[1].max() == pytest.approx(out[0].max())
    assert int(np.argmax(out[1])) == int(np.argmax(out[0]))
    kept = np.isfinite(out[1])
    assert np.allclose(out[1][kept], out[0][kept])
    assert np.all(out[0][~kept] < out[0].max())


def _plain_trunk(net, x):
    """The trunk as written before its shortcuts: every layer a full 3 x 3 dilated conv."""
    h = torch.relu(net.stem(x))
    for conv, g in zip(net.convs, net.glob, strict=True):
        y = conv(h)
        pooled = torch.cat([y.mean((2, 3)), y.amax((2, 3))], 1)
        h = torch.relu(h + y + g(pooled)[:, :, None, None])
    return h


@pytest.mark.parametrize("shape", [(3, 5, 5), (2, 4, 7), (2, 8, 8), (1, 9, 3), (2, 12, 12)])
def test_the_fast_trunk_computes_the_plain_one(shape):
    """The centre-tap shortcut (a dilation past the grid) and the channels-last layout change
    the time, not the numbers."""
    torch.manual_seed(1)
    net = PomoNet(16, 4, 16).eval()
    n, rows, cols = shape
    x = torch.randn(n, N_PLANES, rows, cols)
    with torch.no_grad():
        want = _plain_trunk(net, x)
        torch.testing.assert_close(net.trunk(x), want, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(net.inference_layout().trunk(x), want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("rows,cols", [(5, 5), (4, 7), (12, 12)])
@pytest.mark.parametrize("layout", ["plain", "channels_last"])
def test_logits_sym_is_the_readout_of_trunk_sym(rows, cols, layout):
    """The search's inference path (planes gathered into channels-last, only the read cells
    mapped back, in-place sums) gives exactly the logits of trunk_sym + readout, every view."""
    from planner.pomo.net import logits_sym, trunk_sym

    torch.manual_seed(2)
    net = PomoNet(8, 4, 8).eval()
    if layout == "channels_last":
        net = net.inference_layout()
    ks = transforms_for(rows, cols)
    n, U = 2 * len(ks), 3
    views = views_of([(2 * i, 2 * i + 2, k) for i, k in enumerate(ks)])
    gen = torch.Generator().manual_seed(3)
    x = torch.randn(n, N_PLANES, rows, cols, generator=gen)
    pos = torch.randint(0, rows * cols, (n, U), generator=gen)
    tgt = torch.randint(0, rows * cols, (n, U, 5), generator=gen)
    uav_f = torch.randn(n, U, 3, generator=gen)
    act_f = torch.randn(n, U, 5, 5, generator=gen)
    # the reference runs with autograd on: the plain sums, not the in-place ones
    want = net.readout(trunk_sym(net, x, views), pos, tgt, uav_f, act_f).detach()
    with torch.inference_mode():
        got = logits_sym(net, x, pos, tgt, uav_f, act_f, views)
    assert torch.equal(got, want)
    # the in-place sums (no autograd) and the autograd form compute the same trunk
    with torch.no_grad():
        no_grad = net.trunk(x)
    assert torch.equal(net.trunk(x).detach(), no_grad)
    assert not torch.equal(got, torch.zeros_like(got))


@pytest.mark.parametrize("seed", [3, 11])
def test_compiled_decision_is_the_numpy_one(seed):
    """The compiled in-order decision gives the moves and masks of the numpy reference, with
    and without sampling noise, over a frame with crowded cells, done envs and left UAVs."""
    from planner.pomo.net import decide_in_order, decide_in_order_numpy

    sc = generate_scenario(seed)
    d = sc.model_dump()
    d["uav"]["count"] = d["uav"]["max_count"] = min(8, sc.n_cells)
    sc = parse_scenario(d)
    model = SystemModel.from_scenario(sc)
    tables = CellTables(model)
    core = SwarmBatch(model, 6)
    core.reset()
    core.active[1, 0] = False  # a UAV that left
    rng = np.random.default_rng(seed)
    moved = 0
    while not core.done.all():
        logits = rng.normal(size=(core.B, core.U, 5)).astype(np.float32)
        logits[0, :, 0] = 5.0  # ties and a strong hover
        logits[0, :, 1] = 5.0
        noise = rng.gumbel(size=logits.shape)
        noise[::2] = 0.0
        for nz in (None, noise):
            a, m = decide_in_order(core, tables, logits, nz)
            a_ref, m_ref = decide_in_order_numpy(core, tables, logits, nz)
            np.testing.assert_array_equal(a, a_ref)
            np.testing.assert_array_equal(m, m_ref)
        moved += int((a != 0).sum())
        core.step(a)
        if core.slot[2] == 3:
            core.done[2] = True  # an env whose frame is over mid-batch
    assert moved > 0


def test_heldout_targets_without_exact_is_one_clear_error():
    """A heldout run without exact: one line naming the planners to run, not a numpy error."""
    from planner.pomo.eval import heldout_targets

    row = {"scenario": "gen-1", "n_uav": 3, "error": None, "demand_satisfaction": 1.0}
    doc = {"cases": [dict(row, algo="pomo"), dict(row, algo="greedy")]}
    with pytest.raises(ValueError, match="--algos pomo,greedy,exact"):
        heldout_targets(doc)


@pytest.mark.parametrize("seed", [5, 12])
def test_compiled_features_are_the_numpy_ones(seed):
    """The compiled features equal the numpy reference bit for bit over a flown frame (served
    demand, covered cells, a UAV that left, time used)."""
    from planner.pomo.net import decide_in_order

    sc = generate_scenario(seed)
    model = SystemModel.from_scenario(sc)
    tables = CellTables(model)
    core = SwarmBatch(model, 4)
    core.reset()
    core.active[1, 0] = False
    rng = np.random.default_rng(seed)
    checked = 0
    while not core.done.all():
        got, want = tables.features(core), tables.features_numpy(core)
        for g, w in zip(got, want, strict=True):
            assert g.dtype == w.dtype and g.shape == w.shape
            np.testing.assert_array_equal(g, w)
        checked += 1
        logits = rng.normal(size=(core.B, core.U, 5)).astype(np.float32)
        a, _ = decide_in_order(core, tables, logits, None)
        core.step(a)
    assert checked > 3 and core.covered.sum() > core.B
