"""The J a replan is judged by (api/mission/plan_value.py): routes flown from a state."""

from __future__ import annotations

import pytest

from api.mission.plan_value import routes_outcome
from planner.base import SwarmState, get_planner
from sim.config import Scenario
from sim.model import SystemModel


@pytest.mark.parametrize("algo", ["greedy", "pomo"])
def test_a_plans_own_routes_score_what_its_rollout_did(algo):
    """From the state a plan was made in, its routes flown cell by cell give the J and the
    energy of the planner's own rollout (the same frame's return of the model)."""
    sc = Scenario().with_uavs(4)
    plan = get_planner(algo, sc).plan(SwarmState.initial(sc))
    model = SystemModel.from_scenario(sc)
    cols = model.cols
    routes = {u.id: [r * cols + c for r, c in u.cells[1:]] for u in plan.uavs}
    out = routes_outcome(model, SwarmState.initial(sc), routes)
    assert sum(out.energy_j.values()) == pytest.approx(plan.predicted["energy_j"], rel=1e-9)
    if "predicted_return" in plan.extra:
        assert out.j == pytest.approx(plan.extra["predicted_return"], rel=1e-9)
    assert (
        out.unmet_units == 0
        if plan.predicted["demand_satisfaction"] == 1.0
        else out.unmet_units > 0
    )


def test_a_blocked_move_is_tried_again_not_shifted():
    """Two UAVs whose routes cross in one slot (vehicles at their own pace meet): the blocked
    one waits a slot and then flies the rest of its route, serving what it serves."""
    sc = Scenario().with_uavs(2)
    model = SystemModel.from_scenario(sc)
    cols = model.cols
    flat = lambda r, c: r * cols + c  # noqa: E731
    state = SwarmState(cells={0: (4, 0), 1: (4, 2)})
    # UAV 1 wants (4,1) in slot 1, where UAV 0 is going too: one of them is blocked
    routes = {0: [flat(4, 1), flat(3, 1)], 1: [flat(4, 1), flat(3, 1), flat(2, 1)]}
    out = routes_outcome(model, state, routes)
    both_free = routes_outcome(model, state, {0: routes[0], 1: []})
    assert out.energy_j[1] > 0 and out.energy_j[0] == pytest.approx(both_free.energy_j[0])
