"""The plans of ``greedy`` and ``lawnmower`` are a function of (scenario, state) alone: the same
scenario and swarm state give the same routes and predictions (all but the measured
``decision_ms``), from a fresh planner or from one that planned other states in between. This
is what makes a cache of their plans (a proposed ``api.mission.planner_pool`` change) sound."""

from __future__ import annotations

import pytest

from planner.base import SwarmState, get_planner
from sim.config import Scenario


def _stable(plan) -> dict:
    out = plan.to_json()
    out.pop("decision_ms")
    out.pop("solve_ms", None)
    return out


def _states(scenario: Scenario) -> list[SwarmState]:
    first = get_planner("greedy", scenario).plan(SwarmState.initial(scenario, 4))
    mid = {u.id: tuple(u.cells[min(5, len(u.cells) - 1)]) for u in first.uavs}
    visited = frozenset(tuple(c) for u in first.uavs for c in u.cells[:6])
    demand = {tuple(s.cell): max(0, s.demand // 2) for s in scenario.strategic}
    return [
        SwarmState.initial(scenario, 4),
        SwarmState.initial(scenario, 2),
        SwarmState(
            cells=mid,
            slot=5,
            remaining_demand=demand,
            visited=visited,
            time_used_s={u: 30.0 for u in mid},
            battery_fraction={u: 0.8 for u in mid},
        ),
    ]


@pytest.mark.parametrize("name", ["greedy", "lawnmower"])
def test_same_scenario_and_state_same_plan(name):
    scenario = Scenario()
    states = _states(scenario)
    fresh = [_stable(get_planner(name, scenario).plan(s)) for s in states]
    reused = get_planner(name, scenario)
    for _ in range(2):  # the same planner object, other states planned in between
        assert [_stable(reused.plan(s)) for s in reversed(states)] == fresh[::-1]
    assert fresh[0] != fresh[2]  # the states do matter
    assert all(p["uavs"] for p in fresh)
