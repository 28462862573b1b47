"""The plan's typed routes (sim.plan_types): what Plan holds, its JSON form, and the parse back."""

import json

import pytest

from planner.base import Plan, SwarmState, get_planner
from sim.config import Scenario
from sim.plan_types import PlanFormatError, RoutePlan, StrategicDemand, UavRoute


@pytest.fixture(scope="module")
def plan() -> Plan:
    sc = Scenario()
    return get_planner("greedy", sc).plan(SwarmState(cells={0: (4, 0), 3: (4, 3)}, slot=20))


def test_plan_holds_typed_routes(plan):
    sc = Scenario()
    assert isinstance(plan, RoutePlan) and not isinstance(plan.to_json(), RoutePlan)
    assert [u.id for u in plan.uavs] == [0, 3]
    assert all(isinstance(u, UavRoute) and isinstance(u.cells, tuple) for u in plan.uavs)
    assert (
        plan.route(3).cells[0] == (4, 3) and len(plan.route(3).cells) == sc.mission.slots - 20 + 1
    )
    with pytest.raises(KeyError):
        plan.route(1)
    assert plan.strategic == tuple(
        StrategicDemand(cell=tuple(s.cell), demand=s.demand) for s in sc.strategic
    )
    with pytest.raises(AttributeError):  # frozen
        plan.uavs[0].id = 7


def test_json_form_is_the_documented_one(plan):
    """The shape `swarmplan plan --json` has always printed: lists of ints, not tuples."""
    out = json.loads(json.dumps(plan.to_json()))
    assert out == plan.to_json()  # nothing a JSON round trip changes (no tuples)
    assert list(out)[:7] == [
        "algo",
        "n_uav",
        "grid",
        "strategic",
        "uavs",
        "predicted",
        "decision_ms",
    ]
    assert out["strategic"] == [
        {"cell": list(s.cell), "demand": s.demand} for s in Scenario().strategic
    ]
    assert out["uavs"][1] == {"id": 3, "cells": [list(c) for c in plan.route(3).cells]}
    assert out["n_uav"] == 2 and out["grid"] == [5, 5]


def test_json_round_trip(plan):
    doc = plan.to_json()
    assert tuple(UavRoute.from_json(u) for u in doc["uavs"]) == plan.uavs
    assert tuple(StrategicDemand.from_json(s) for s in doc["strategic"]) == plan.strategic


@pytest.mark.parametrize(
    "obj,message",
    [
        ({"cells": [[0, 0]]}, r"^uavs\.2: needs 'id' and 'cells'$"),
        ({"id": "x", "cells": []}, r"^uavs\.2\.id: 'x' is not an integer$"),
        ({"id": 1, "cells": "0,0"}, r"^uavs\.2\.cells: expected a list of \[row, col\]$"),
        (
            {"id": 1, "cells": [[0, 0], [1]]},
            r"^uavs\.2\.cells\.1: \[1\] is not \[row, col\] integers$",
        ),
        ({"id": 1, "cells": [[0, "a"]]}, r"^uavs\.2\.cells\.0: \[0, 'a'\] is not \[row, col\]"),
    ],
)
def test_bad_route_json_names_the_field(obj, message):
    with pytest.raises(PlanFormatError, match=message):
        UavRoute.from_json(obj, where="uavs.2")


def test_bad_strategic_json_names_the_field():
    with pytest.raises(PlanFormatError, match=r"^strategic: needs 'cell' and 'demand'$"):
        StrategicDemand.from_json({"cell": [1, 1]})
    with pytest.raises(PlanFormatError, match=r"^strategic\.cell: \[1\] is not \[row, col\]"):
        StrategicDemand.from_json({"cell": [1], "demand": 2})
