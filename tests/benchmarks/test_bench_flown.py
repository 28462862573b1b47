"""``swarmplan bench flown`` (issue 22 §5): held-out layouts flown end to end over REST through
``serve``'s own emulator, both firmware personalities and both kinematics, against the plan."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import pytest

from benchmarks.bench_flown import flown_cases, fly_case, mission_body, run_benchmark
from sim.generator import generate_scenario


def test_cases_come_from_evaluation_seeds_and_map_to_a_rest_body():
    cases = flown_cases(6, max_side=6)
    assert len(cases) == 6 and all(c["seed"] >= 1_000_000 for c in cases)
    assert all(4 <= min(c["scenario"].grid.rows, c["scenario"].grid.cols) for c in cases)
    body = mission_body(cases[0], planner=None)
    sc = cases[0]["scenario"]
    assert body["grid"] == {"rows": sc.grid.rows, "cols": sc.grid.cols}
    assert body["area"]["width_m"] == 88.0 * sc.grid.cols and "origin" not in body["area"]
    assert body["slots"] == sc.mission.slots and body["n_vehicles"] == cases[0]["n_uav"]


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_short_bench_flown_meets_its_targets():
    """Six held-out layouts, each flown through a fresh ``serve --emulate U``, the four
    personality x kinematics pairs in turn: every case flies at least its first plan's predicted
    satisfaction (0 units of tolerance), no end is untruthful, and the flown energy stays
    within 10 % of the plan's."""
    out = run_benchmark(cases=6, max_side=6, speedup=40.0, end_timeout_s=120.0)
    s = out["summary"]
    assert s["errors"] == 0 and s["stuck"] == 0, json.dumps(out["cases"])[:3000]
    assert set(out["by_personality"]) == {
        "px4/point",
        "px4/firmware",
        "ardupilot/point",
        "ardupilot/firmware",
    }
    assert s["share_flew_predicted"] == 1.0, json.dumps(out["cases"])[:3000]
    assert s["untruthful_ends"] == 0
    assert s["worst_flown_over_predicted_energy"] <= 1.10, json.dumps(out["cases"])[:3000]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_the_8x8_six_uav_layout_flies_its_plan():
    """The issue's worst case: an 8 x 8 held-out grid with 6 UAVs over 36 slots. Before, a
    vehicle's early finish moved the swarm's slot to the end of the frame and a dozen replans
    each predicted less (72 % and 76 % flown against a plan of 100 %, reported ``completed``);
    now every vehicle flies its route and the end says what was served."""
    sc = generate_scenario(1_000_104)
    assert (sc.grid.rows, sc.grid.cols) == (8, 8)
    m = sc.mission
    sc = sc.model_copy(
        update={"mission": m.model_copy(update={"slots": 36, "t_max_s": m.t_max_s * 36 / m.slots})}
    )
    case = {"seed": 1_000_104, "scenario": sc, "n_uav": 6}
    with tempfile.TemporaryDirectory() as tmp:
        row = fly_case(
            case,
            firmware="px4",
            kinematics="point",
            speedup=20.0,
            planner=None,
            end_timeout_s=120.0,
            tmp=Path(tmp),
        )
    assert "error" not in row, row
    assert row["flown_satisfaction"] >= row["predicted_satisfaction"], row
    assert row["truthful_end"] and row["flew_predicted"], row
    assert row["replans"] == 0, row
