import pytest

from planner.base import SwarmState, get_planner, planner_names
from sim.config import Scenario

from ..helpers import assert_legal


def test_registry_has_every_planner():
    assert set(planner_names()) >= {
        "meta",
        "ppo",
        "a2c",
        "dqn",
        "shared",
        "greedy",
        "lawnmower",
        "exact",
    }


@pytest.mark.parametrize("name", ["greedy", "lawnmower"])
@pytest.mark.parametrize("n_uav", [1, 3, 4, 7])
def test_classical_plans_are_legal(name, n_uav):
    sc = Scenario().with_uavs(n_uav)
    plan = get_planner(name, sc).plan()
    assert plan.n_uav == n_uav
    assert_legal(plan)
    assert plan.predicted["coverage"] > 0


def test_greedy_serves_all_demand():
    plan = get_planner("greedy", Scenario().with_uavs(4)).plan()
    assert plan.predicted["demand_satisfaction"] == 1.0


def test_plan_from_mid_frame_state():
    sc = Scenario()
    state = SwarmState(
        cells={0: (0, 0), 2: (3, 3)},
        slot=10,
        remaining_demand={(1, 3): 1},
        visited=frozenset({(0, 0)}),
    )
    plan = get_planner("greedy", sc).plan(state)
    assert [u.id for u in plan.uavs] == [0, 2]
    assert plan.route(0).cells[0] == (0, 0)
    assert len(plan.route(0).cells) <= sc.mission.slots - 10 + 1
    assert_legal(plan)
