"""Mission building and validation: PX4 and ArduPilot conventions, holds from D_data."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mavlink_bridge.errors import MissionValidationError, PlanJsonError
from mavlink_bridge.geodesy import cell_center_wgs84, deg_to_e7
from mavlink_bridge.mission import (
    Firmware,
    MavCmd,
    MissionEnd,
    MissionItem,
    build_mission,
    build_missions,
    first_flight_seq,
    mission_problems,
    missions_equal,
    validate_mission,
    waypoint_cells,
)
from sim.model import SystemModel

PLAN = {
    "algo": "test",
    "n_uav": 2,
    "grid": [5, 5],
    "strategic": [],
    "predicted": {},
    "decision_ms": 0.0,
    "uavs": [
        {"id": 0, "cells": [[4, 0], [3, 0], [3, 0], [2, 0], [2, 1], [1, 1]]},
        {"id": 1, "cells": [[4, 1], [4, 2], [3, 2]]},
    ],
}


def test_px4_mission_starts_with_takeoff_at_seq_0(scenario, origin):
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario, firmware="px4")
    assert [it.command for it in items] == [22, 16, 16, 16, 16, 20]
    assert [it.seq for it in items] == list(range(6))
    assert [it.current for it in items] == [1, 0, 0, 0, 0, 0]
    assert first_flight_seq("px4") == 0
    t = items[0]
    assert t.frame == 6 and t.z == scenario.uav.altitude_m
    lat, lon = cell_center_wgs84(4, 0, origin=origin, scenario=scenario)
    assert (t.x, t.y) == (int(deg_to_e7(lat)), int(deg_to_e7(lon)))
    assert items[-1].frame == 2 and items[-1].params == (0.0, 0.0, 0.0, 0.0)
    assert all(math.isnan(it.param4) for it in items[:-1])  # yaw: PX4 default


def test_holds_are_the_cells_data_collection_time(scenario, origin):
    d = SystemModel.from_scenario(scenario).cell_data_s
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario)
    cols = scenario.grid.cols
    # entered cells after the start: (3,0) (hovered once: hover_s = 0 by default), (2,0), (2,1), (1,1)
    expect = [d[3 * cols + 0], d[2 * cols + 0], d[2 * cols + 1], d[1 * cols + 1]]
    holds = [it.param1 for it in items if it.command == MavCmd.NAV_WAYPOINT]
    assert holds == [float(np.float32(v)) for v in expect]
    assert all(
        it.param2 == 5.0 for it in items if it.command == MavCmd.NAV_WAYPOINT
    )  # min(5, 88/10)


def test_hover_slots_add_hover_time(origin):
    from sim.config import parse_scenario

    sc = parse_scenario({"uav": {"hover_s": 4.0}})
    d = SystemModel.from_scenario(sc).cell_data_s
    items = build_mission(PLAN, 0, origin=origin, scenario=sc)
    assert items[1].param1 == float(np.float32(d[15] + 4.0))
    plan = {"grid": [5, 5], "uavs": [{"id": 0, "cells": [[4, 0], [4, 0], [4, 0], [3, 0]]}]}
    items = build_mission(plan, 0, origin=origin, scenario=sc)
    assert [it.command for it in items] == [22, 16, 16, 20]
    assert items[1].param1 == 8.0 and (items[1].x, items[1].y) == (
        items[0].x,
        items[0].y,
    )  # hold over start


def test_ardupilot_mission_has_home_at_seq_0(scenario, origin):
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario, firmware=Firmware.ARDUPILOT)
    assert [it.command for it in items] == [16, 22, 16, 16, 16, 16, 20]
    home = items[0]
    assert home.frame == 0 and home.z == origin.alt_amsl_m and home.current == 1
    assert (home.x, home.y) == (items[1].x, items[1].y)
    assert first_flight_seq("ardupilot") == 1
    # ArduPilot keeps whole seconds: holds rounded up
    assert all(it.param1 == math.ceil(it.param1) and it.param1 >= 1 for it in items[2:-1])
    assert all(it.param4 == 0.0 for it in items)


def test_land_end(scenario, origin):
    items = build_mission(PLAN, 1, origin=origin, scenario=scenario, end=MissionEnd.LAND)
    last = items[-1]
    assert last.command == MavCmd.NAV_LAND and last.frame == 6
    assert (last.x, last.y) == (items[-2].x, items[-2].y)


def test_build_missions_and_plan_like_objects(scenario, origin):
    class PlanLike:
        def to_json(self):
            return PLAN

    out = build_missions(PlanLike(), origin=origin, scenario=scenario)
    assert sorted(out) == [0, 1]
    assert missions_equal(out[1], build_mission(PLAN, 1, origin=origin, scenario=scenario))


def test_waypoint_cells_map_items_back_to_the_plan(scenario, origin):
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario)
    assert list(waypoint_cells(items, origin=origin, scenario=scenario).values()) == [
        (3, 0),
        (2, 0),
        (2, 1),
        (1, 1),
    ]
    ap = build_mission(PLAN, 0, origin=origin, scenario=scenario, firmware="ardupilot")
    assert sorted(waypoint_cells(ap, origin=origin, scenario=scenario)) == [
        2,
        3,
        4,
        5,
    ]  # home excluded


@pytest.mark.parametrize(
    ("plan", "match"),
    [
        ({"grid": [4, 4], "uavs": [{"id": 0, "cells": [[0, 0]]}]}, "plan.grid.*--scenario"),
        (
            {"grid": [5, 5], "uavs": [{"id": 0, "cells": [[5, 0]]}]},
            r"plan.uavs.0.cells.0: \[5, 0\] is outside",
        ),
        ({"grid": [5, 5], "uavs": []}, "plan.uavs: missing or empty"),
        ({"grid": [5, 5], "uavs": [{"id": 0}]}, "needs 'id' and 'cells'"),
        ({"grid": [5, 5], "uavs": [{"id": 0, "cells": []}]}, "empty"),
        ({"grid": [5, 5], "uavs": [{"id": 0, "cells": [["a", 1]]}]}, "integers"),
        ([1, 2], "expected the JSON object"),
    ],
)
def test_bad_plans_say_what_is_wrong(plan, match, scenario, origin):
    with pytest.raises(PlanJsonError, match=match):
        build_mission(plan, 0, origin=origin, scenario=scenario)


def test_unknown_uav(scenario, origin):
    with pytest.raises(PlanJsonError, match="uav 7: not in the plan"):
        build_mission(PLAN, 7, origin=origin, scenario=scenario)


def _good(scenario, origin):
    return build_mission(PLAN, 0, origin=origin, scenario=scenario)


def test_validation_catches_each_problem(scenario, origin):
    items = _good(scenario, origin)
    assert mission_problems(items, firmware="px4") == []
    gap = items[:2] + [replace(it, seq=it.seq + 1) for it in items[2:]]
    assert any("expected 2" in p for p in mission_problems(gap))
    two = [replace(items[0])] + [replace(items[1], current=1)] + items[2:]
    assert any("2 items marked current" in p for p in mission_problems(two))
    none = [replace(items[0], current=0)] + items[1:]
    assert any("0 items marked current" in p for p in mission_problems(none))
    assert mission_problems(none, require_current=False) == []
    bad_lat = items[:1] + [replace(items[1], x=910_000_000)] + items[2:]
    assert any("item 1: latitude 91.0" in p for p in mission_problems(bad_lat))
    bad_lon = items[:1] + [replace(items[1], y=-1_810_000_000)] + items[2:]
    assert any("item 1: longitude" in p for p in mission_problems(bad_lon))
    bad_frame = items[:1] + [replace(items[1], frame=2)] + items[2:]
    assert any("item 1: command 16 carries a position" in p for p in mission_problems(bad_frame))
    unknown_frame = items[:1] + [replace(items[1], frame=99)] + items[2:]
    assert any("frame 99 is not a MAV_FRAME" in p for p in mission_problems(unknown_frame))
    nan_alt = items[:1] + [replace(items[1], z=math.nan)] + items[2:]
    assert any("altitude z is nan" in p for p in mission_problems(nan_alt))
    neg_hold = items[:1] + [replace(items[1], param1=-1.0)] + items[2:]
    assert any("hold time" in p for p in mission_problems(neg_hold))
    jump = items + [MissionItem(seq=len(items), command=177, frame=2, param1=99.0)]
    assert any("DO_JUMP target 99" in p for p in mission_problems(jump))
    assert mission_problems([]) == ["mission: no items; a mission needs at least one"]
    with pytest.raises(MissionValidationError, match="item 1: latitude") as info:
        validate_mission(bad_lat, sysid=3)
    assert info.value.sysid == 3 and info.value.problems


def test_firmware_conventions_are_checked(scenario, origin):
    px4 = _good(scenario, origin)
    ap = build_mission(PLAN, 0, origin=origin, scenario=scenario, firmware="ardupilot")
    assert any(
        "ArduPilot reads seq 0 as home" in p for p in mission_problems(px4, firmware="ardupilot")
    )
    assert any("PX4 flies seq 0" in p for p in mission_problems(ap, firmware="px4"))


def test_same_as_treats_nan_and_float32():
    a = MissionItem(
        seq=0, command=16, frame=6, param1=0.1, param4=math.nan, x=1, y=2, z=10.0, current=1
    )
    b = replace(a, param1=float(np.float32(0.1)), current=0)
    assert a.same_as(b) and not a.same_as(b, ignore_current=False)
    c = replace(a, param4=0.0)
    assert not a.same_as(c) and a.same_as(c, nan_as_zero=True)


def test_altitude_override_and_bounds(scenario, origin):
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario, altitude_m=50.0)
    assert {it.z for it in items if it.command in (16, 22)} == {50.0}
    with pytest.raises(PlanJsonError, match="altitude_m"):
        build_mission(PLAN, 0, origin=origin, scenario=scenario, altitude_m=-5.0)


def test_a_typed_plan_and_its_json_give_the_same_routes():
    # the plan crosses the layers typed (sim.plan_types.RoutePlan); its JSON is the file form
    from mavlink_bridge.mission import plan_uav_cells
    from planner.base import SwarmState, get_planner
    from sim.config import Scenario
    from sim.plan_types import RoutePlan

    sc = Scenario()
    plan = get_planner("greedy", sc).plan(SwarmState.initial(sc, 3))
    assert isinstance(plan, RoutePlan)
    typed = plan_uav_cells(plan, scenario=sc)
    assert typed == plan_uav_cells(plan.to_json(), scenario=sc)
    assert sorted(typed) == [0, 1, 2]
    assert [typed[u][0] for u in range(3)] == sc.start_cells()[:3]  # cells[0]: the start cell
