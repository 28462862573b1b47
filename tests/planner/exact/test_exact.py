"""The exact planner: CP-SAT against the DP and brute force on small frames, replayed J, caps."""

import itertools
import json

import numpy as np
import pytest

from planner.base import SwarmState, get_planner, state_to_core
from planner.exact.planner import (
    PROOF_REL_GAP,
    ExactTooLargeError,
    frame_schedule,
    replay,
    solve_cpsat,
    solve_dp,
)
from sim.config import parse_scenario
from sim.core import SwarmBatch
from sim.model import SystemModel

from ..helpers import assert_legal


def tiny(rows=2, cols=3, slots=3, uavs=2, strategic=(((0, 1), 2),), max_count=None, **extra):
    d = {
        "grid": {"rows": rows, "cols": cols},
        "area": {"width_m": 88.0 * cols, "height_m": 88.0 * rows},
        "strategic": [{"cell": list(c), "demand": k} for c, k in strategic],
        "uav": {"count": uavs, "max_count": max_count or uavs},
        "mission": {"slots": slots},
    }
    for k, v in extra.items():
        d.setdefault(k, {}).update(v)
    return parse_scenario(d)


def brute_force(core: SwarmBatch) -> float:
    """Best return J over every joint action sequence of the UAVs that ever fly, in one batch."""
    fs = frame_schedule(core)
    uavs = fs.uavs
    n = len(uavs) * fs.H
    seqs = np.array(list(itertools.product(range(5), repeat=n)), dtype=np.int64)
    seqs = seqs.reshape(-1, fs.H, len(uavs))
    big = core.clone(np.zeros(len(seqs), dtype=np.int64))
    ret = np.zeros(len(seqs))
    for m in range(fs.H):
        a = np.zeros((len(seqs), core.U), dtype=np.int64)
        a[:, uavs] = seqs[:, m]
        r, _ = big.step(a)
        ret += r.sum(axis=1)
    return float(ret.max())


def core_of(sc, state=None, forbid=()):
    model = SystemModel.from_scenario(sc)
    for r, c in forbid:  # eq. 6 fails there
        model.cell_rate_ok[r * sc.grid.cols + c] = False
    return state_to_core(model, state or SwarmState.initial(sc))


def check_against_dp(core, *, brute=False, time_limit_s=20.0):
    res = solve_cpsat(core, time_limit_s=time_limit_s)
    assert res.optimal_proven, res.report()
    dp = solve_dp(core)
    assert dp is not None
    # the DP's and the program's optimum agree (to the program's rounding)
    assert res.objective_j == pytest.approx(dp[1], abs=max(res.rounding_j, 1e-9) + 1e-9)
    if brute:
        assert res.objective_j == pytest.approx(brute_force(core), abs=res.rounding_j + 1e-9)
    # objective_j is the J of replaying the returned plan, from a fresh copy, to 1e-6
    j, blocked, _ = replay(core.clone([0]), 0, res.seq)
    assert blocked == 0
    assert j == pytest.approx(res.objective_j, abs=1e-6)
    assert res.model_j == pytest.approx(res.objective_j, abs=1e-6)
    assert res.bound_j >= res.objective_j - 1e-9
    assert (
        res.bound_j - res.objective_j
        <= max(res.rounding_j, PROOF_REL_GAP * abs(res.objective_j)) + 1e-9
    )
    return res


BRUTE_CASES = {
    "2x3-u2": tiny(),
    "2x3-two-strategic": tiny(strategic=(((0, 0), 1), ((1, 2), 2))),
    "2x2-crowded": tiny(rows=2, cols=2, slots=3, uavs=2, strategic=(((0, 1), 3),)),
    "2x3-u1-join-leave": tiny(
        uavs=1,
        max_count=2,
        slots=3,
        swarm={"schedule": [{"slot": 1, "join": 1}, {"slot": 2, "leave": 1}]},
    ),
}


@pytest.mark.parametrize("name", list(BRUTE_CASES))
def test_program_matches_dp_and_brute_force(name):
    check_against_dp(core_of(BRUTE_CASES[name]), brute=True)


def test_dp_matches_brute_force_with_a_forbidden_cell():
    core = core_of(tiny(strategic=(((1, 2), 2),)), forbid=[(0, 1)])
    assert not core._cell_ok[1]
    res = check_against_dp(core, brute=True)
    # nobody ever enters the forbidden cell
    seq_core = core.clone([0])
    for a in res.seq:
        seq_core.step(a[None])
        assert 1 not in set(seq_core.pos[0].tolist())


DP_CASES = {
    "3x3-u2": tiny(rows=3, cols=3, slots=4, uavs=2),
    "3x3-u3-3slots": tiny(rows=3, cols=3, slots=3, uavs=3, strategic=(((0, 0), 2), ((1, 2), 1))),
    "3x3-tmax-binds": tiny(rows=3, cols=3, slots=5, uavs=2, mission={"t_max_s": 30.0}),
    # the joiner's launch cell (1, 2) may be held then: it takes the first free start cell
    "2x3-join-into-held-launch-cell": tiny(
        slots=3,
        uavs=2,
        max_count=3,
        strategic=(((1, 2), 1), ((0, 0), 1)),
        swarm={"schedule": [{"slot": 1, "join": 1}]},
    ),
    "2x3-u3-leave": tiny(slots=4, uavs=3, swarm={"schedule": [{"slot": 2, "leave": 1}]}),
    # T_max lets each UAV move twice: the frame can end (no UAV can move) before the join
    "3x3-early-end-before-join": tiny(
        rows=3,
        cols=3,
        slots=5,
        uavs=2,
        max_count=3,
        mission={"t_max_s": 20.0},
        swarm={"schedule": [{"slot": 4, "join": 1}]},
    ),
    "2x2-complete-early": tiny(rows=2, cols=2, slots=5, uavs=2, strategic=(((0, 0), 1),)),
}


@pytest.mark.parametrize("name", list(DP_CASES))
def test_program_matches_dp(name):
    check_against_dp(core_of(DP_CASES[name]))


def test_forbidden_cells_and_mid_frame_state():
    sc = tiny(rows=3, cols=3, slots=5, uavs=2, strategic=(((0, 2), 2), ((2, 2), 1)))
    state = SwarmState(
        cells={0: (1, 0), 1: (2, 1)},
        slot=1,
        remaining_demand={(0, 2): 1, (2, 2): 1},
        visited=frozenset({(1, 0), (1, 1), (0, 0)}),
        time_used_s={0: 9.0, 1: 9.0},
    )
    core = core_of(sc, state, forbid=[(1, 1), (0, 1)])
    assert core.covered[0, 4] and core.slot[0] == 1
    check_against_dp(core)


def test_early_end_before_a_join_is_modelled():
    core = core_of(DP_CASES["3x3-early-end-before-join"])
    res = solve_cpsat(core, time_limit_s=20)
    assert any("early end" in n for n in res.notes)


def test_planner_reports_exact_block_and_is_legal():
    sc = tiny()
    plan = get_planner("exact", sc, time_limit_s=10).plan()
    ex = plan.extra["exact"]
    assert plan.extra["optimal_proven"] is True and plan.extra["method"] == "cpsat"
    assert {"method", "optimal_proven", "objective_j", "bound_j", "gap", "solve_s"} <= set(ex)
    assert ex["optimal_proven"] is True and 0.0 <= ex["gap"] <= 1e-6
    assert_legal(plan)
    assert plan.predicted["demand_satisfaction"] == 1.0
    # the planner's plan, replayed from a fresh core, has J = objective_j
    planner = get_planner("exact", sc, time_limit_s=10)
    planner.plan()
    j, _, _ = replay(core_of(sc), 0, planner._seq[0])
    assert j == pytest.approx(planner.results[0].objective_j, abs=1e-6)


def test_batched_envs_are_solved_one_by_one():
    sc = tiny()
    model = SystemModel.from_scenario(sc)
    core = SwarmBatch(model, 2)
    core.reset()
    core.set_state(1, cells={0: 0, 1: 5}, slot=1)
    planner = get_planner("exact", sc, time_limit_s=10)
    ret = np.zeros(2)
    while not core.done.all():
        r, _ = core.step(planner.actions(core))
        ret += r.sum(axis=1)
    assert len(planner.results) == 2 and planner.optimal_proven
    for b in range(2):
        assert ret[b] == pytest.approx(planner.results[b].objective_j, abs=1e-6)
        assert ret[b] == pytest.approx(solve_dp(core_of(sc) if b == 0 else _b1(sc))[1], abs=1e-5)


def _b1(sc):
    core = SwarmBatch(SystemModel.from_scenario(sc), 1)
    core.reset()
    core.set_state(0, cells={0: 0, 1: 5}, slot=1)
    return core


def test_random_events_are_not_claimed_optimal():
    sc = tiny(uavs=1, max_count=2, swarm={"join_prob": 0.5})
    res = solve_cpsat(core_of(sc), time_limit_s=10)
    assert res.optimal_proven is False and res.bound_j is None
    assert any("random" in n for n in res.notes)


def test_oversize_refused_before_building(monkeypatch):
    import planner.exact.planner as ex

    def boom(*a, **k):
        raise AssertionError("the program was built")

    monkeypatch.setattr(ex, "_Program", boom)
    sc = parse_scenario({"grid": {"rows": 64, "cols": 64}, "uav": {"count": 10, "max_count": 10}})
    planner = get_planner("exact", sc, time_limit_s=5)
    with pytest.raises(ExactTooLargeError) as err:
        planner.plan()
    msg = str(err.value)
    assert "4096 x 24 x 10" in msg and "max_size=30000" in msg and "raise max_size" in msg
    small = tiny(rows=3, cols=3, slots=4)
    with pytest.raises(ExactTooLargeError, match="max_memory_mb"):
        get_planner("exact", small, max_memory_mb=0.001).plan()


def test_cli_plan_exact_json_and_one_line_error(tmp_path, capsys):
    from api.cli import main

    p = tmp_path / "tiny.json"
    p.write_text(
        json.dumps(
            {
                "grid": {"rows": 2, "cols": 3},
                "area": {"width_m": 264, "height_m": 176},
                "strategic": [{"cell": [0, 1], "demand": 2}],
                "uav": {"count": 2, "max_count": 2},
                "mission": {"slots": 3},
            }
        )
    )
    argv = ["plan", "--algo", "exact", "--scenario", str(p), "--json", "--time-limit-s", "10"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["exact"]["optimal_proven"] is True and out["optimal_proven"] is True
    big = tmp_path / "big.json"
    big.write_text(json.dumps({"grid": {"rows": 40, "cols": 40}}))
    assert main(["plan", "--algo", "exact", "--scenario", str(big), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("swarmplan: error: exact: cells x slots x UAVs") and "\n" not in err
    assert main(["plan", "--algo", "greedy", "--time-limit-s", "0", "--json"]) == 2
    assert "--time-limit-s" in capsys.readouterr().err


def test_short_time_limit_still_plans_with_a_valid_bound():
    from sim.config import Scenario

    sc = Scenario()
    core = core_of(sc)
    res = solve_cpsat(core, time_limit_s=0.5)
    j, blocked, _ = replay(core, 0, res.seq)
    assert blocked == 0 and j == pytest.approx(res.objective_j, abs=1e-6)
    assert res.bound_j is None or res.bound_j >= res.objective_j - 1e-9


def test_start_cell_order_cuts_keep_the_walk_bound_valid_and_tighten_it():
    """Two UAVs on a 1 x 2 grid can only swap cells, which the core blocks: hovering is
    optimal. Without the start-cell cuts the walk relaxation lets them swap (a higher bound)."""
    from planner.exact.planner import _Program, _WalkRelaxation

    core = core_of(tiny(rows=1, cols=2, slots=3, uavs=2, strategic=()))
    dp = solve_dp(core)
    assert dp is not None
    prog = _Program(core, 0, 1e7)
    loose, _ = _WalkRelaxation(prog, order_cuts=False).solve(10.0, 1)
    tight, _ = _WalkRelaxation(prog).solve(10.0, 1)
    assert loose > dp[1] + 0.1  # the swap covers both start cells
    assert dp[1] - 1e-6 <= tight <= dp[1] + 1e-4
    check_against_dp(core, brute=True)


@pytest.mark.parametrize("name", ["2x3-u2", "3x3-u2", "2x3-join-into-held-launch-cell"])
def test_entry_profile_ladder_finds_the_optimum_alone(name):
    """Without heuristic warm starts the ladder's scheduled walks are the optimum (DP)."""
    cases = {**BRUTE_CASES, **DP_CASES}
    core = core_of(cases[name])
    res = solve_cpsat(core, time_limit_s=20, use_heuristic_hints=False)
    assert res.optimal_proven and res.hint_from.startswith("ladder-"), res.report()
    assert any("entry-profile ladder" in n for n in res.notes)
    dp = solve_dp(core)
    assert res.objective_j == pytest.approx(dp[1], abs=res.rounding_j + 1e-9)
    j, blocked, _ = replay(core.clone([0]), 0, res.seq)
    assert blocked == 0 and j == pytest.approx(res.objective_j, abs=1e-6)


def test_entry_profile_ladder_lowers_the_bound_validly():
    """On a crowded 2 x 2 frame the profiles near the no-waste one cannot be flown: the ladder
    lowers the walk bound, and the bound stays above the DP's optimum."""
    core = core_of(BRUTE_CASES["2x2-crowded"])
    res = solve_cpsat(core, time_limit_s=20, use_heuristic_hints=False)
    lowered = [n for n in res.notes if n.startswith("entry-profile ladder: distance >=")]
    assert lowered, res.notes
    dp = solve_dp(core)
    assert res.bound_j >= dp[1] - 1e-9
    assert res.optimal_proven and res.objective_j == pytest.approx(dp[1], abs=res.rounding_j)


def test_walk_lns_improves_a_poor_plan_and_keeps_it_legal():
    """From the all-hover plan the walk LNS finds better, legal plans (a primal heuristic)."""
    import time

    from planner.exact.ladder import _walk_lns
    from planner.exact.planner import _Program

    core = core_of(tiny(rows=3, cols=3, slots=5, uavs=4, max_count=4))
    prog = _Program(core, 0, 1e7)
    hover = [np.zeros(core.U, dtype=np.int64) for _ in range(prog.fs.H)]
    j0, _, _ = replay(core, 0, hover)
    cands = {"hover": hover}
    notes: list[str] = []
    _walk_lns(prog, j0 + 100.0, cands, notes, time.perf_counter() + 20.0, 2.0)
    assert "walk-lns" in cands and notes and notes[0].startswith("walk LNS:")
    j, blocked, _ = replay(core.clone([0]), 0, cands["walk-lns"])
    assert blocked == 0 and j > j0 + 0.1


@pytest.mark.parametrize(("limit_s", "wide"), [(0.5, False), (60.0, True)])
def test_a_short_call_takes_pomos_bounded_search_as_its_hint(monkeypatch, limit_s, wide):
    """The wide sampling hint takes seconds by itself: a call with less time than
    POMO_WIDE_HINT_MIN_S must not start it (a 0.5 s call took ~5 s)."""
    import planner.exact.planner as ex
    import planner.pomo.planner as pomo
    from sim.config import Scenario

    asked = []
    real_init = pomo.PomoPlanner.__init__

    def spy(self, scenario, *args, samples=None, **kw):
        asked.append(samples)
        real_init(self, scenario, *args, samples=samples, **kw)

    monkeypatch.setattr(pomo.PomoPlanner, "__init__", spy)
    monkeypatch.setattr(
        ex, "_rollout", lambda core, b, planner: []
    )  # the hint itself is not the point
    ex._pomo_plan(core_of(Scenario()), 0, limit_s)
    assert len(asked) == 1 and (asked[0] is not None) == wide, asked
