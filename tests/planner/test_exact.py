import itertools

import numpy as np
import pytest

from planner.base import SwarmState, get_planner, state_to_core
from planner.exact import solve_dp
from sim.config import parse_scenario
from sim.core import SwarmBatch
from sim.model import SystemModel

from .helpers import assert_legal


def tiny(rows=2, cols=3, slots=3, uavs=2, strategic=(((0, 1), 2),)):
    return parse_scenario(
        {
            "grid": {"rows": rows, "cols": cols},
            "area": {"width_m": 88.0 * cols, "height_m": 88.0 * rows},
            "strategic": [{"cell": list(c), "demand": d} for c, d in strategic],
            "uav": {"count": uavs, "max_count": uavs},
            "mission": {"slots": slots},
        }
    )


def brute_force(sc) -> float:
    """Best return J over every joint action sequence, all in one batch."""
    model = SystemModel.from_scenario(sc)
    U, M = sc.uav.count, sc.mission.slots
    seqs = np.array(list(itertools.product(range(5), repeat=U * M)), dtype=np.int64).reshape(
        -1, M, U
    )
    core = SwarmBatch(model, len(seqs), n_slots=U)
    core.reset(n_active=U)
    ret = np.zeros(len(seqs))
    for m in range(M):
        r, res = core.step(seqs[:, m])
        ret += r.sum(axis=1)
    return float(ret.max())


@pytest.mark.parametrize(
    "sc",
    [
        tiny(),
        tiny(strategic=(((0, 0), 1), ((1, 2), 2))),
        tiny(rows=2, cols=2, slots=3, uavs=2, strategic=(((0, 1), 3),)),
    ],
)
def test_dp_is_optimal_vs_brute_force(sc):
    model = SystemModel.from_scenario(sc)
    core = state_to_core(model, SwarmState.initial(sc))
    seq, value = solve_dp(core)
    assert value == pytest.approx(brute_force(sc), abs=1e-9)
    # replaying the plan gives that value
    ret = 0.0
    for a in seq:
        r, res = core.step(a[None])
        ret += float(r.sum())
    assert ret == pytest.approx(value, abs=1e-9)


def test_exact_planner_reports_proof_and_is_legal():
    sc = tiny()
    plan = get_planner("exact", sc).plan()
    assert plan.extra["optimal_proven"] is True
    assert_legal(plan)
    assert plan.predicted["demand_satisfaction"] == 1.0


def test_exact_falls_back_to_routing():
    sc = tiny(rows=3, cols=3, slots=6, uavs=2)
    plan = get_planner("exact", sc, max_states=50, time_limit_s=0.3).plan()
    assert plan.extra["optimal_proven"] is False
    assert plan.extra["method"] == "ortools"
    assert_legal(plan)
