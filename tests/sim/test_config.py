"""The typed scenario: paper defaults, files, and errors that name the field."""

import json

import pytest

from sim.config import (
    ENVIRONMENT_PRESETS,
    Scenario,
    load_scenario,
    parse_scenario,
    scenario_problems,
)
from sim.errors import ScenarioError
from sim.model import SystemModel


def test_default_is_the_paper():
    s = Scenario()
    assert (s.area.width_m, s.area.height_m) == (440.0, 440.0)
    assert s.n_cells == 25 and len(s.strategic) == 3
    assert s.channel.environment == "urban" and s.channel.constants() == (11.95, 0.14, 3.0, 23.0)
    u = s.uav
    assert (u.max_tx_power_w, u.speed_m_s, u.p_oper_w, u.p_comm_w) == (0.2, 10.0, 300.0, 5.0)
    assert (s.channel.noise_dbm, s.channel.bandwidth_hz, s.devices.packet_bits) == (
        -170.0,
        1e6,
        1e6,
    )
    assert (s.learning.gamma, s.learning.learning_rate) == (0.85, 1e-4)


def test_presets_table():
    assert ENVIRONMENT_PRESETS["suburban"] == (4.88, 0.43, 0.1, 21.0)
    assert ENVIRONMENT_PRESETS["dense-urban"] == (12.08, 0.11, 1.6, 23.0)
    assert ENVIRONMENT_PRESETS["high-rise"] == (27.23, 0.08, 2.3, 34.0)


def test_yaml_and_json_round_trip(tmp_path):
    data = {
        "grid": {"rows": 4, "cols": 6},
        "strategic": [{"cell": [3, 5], "demand": 4}],
        "uav": {"count": 3},
    }
    pj = tmp_path / "s.json"
    pj.write_text(json.dumps(data))
    py = tmp_path / "s.yaml"
    py.write_text(
        "grid: {rows: 4, cols: 6}\nstrategic:\n  - {cell: [3, 5], demand: 4}\nuav: {count: 3}\n"
    )
    a, b = load_scenario(pj), load_scenario(py)
    assert a == b and a.grid.cols == 6 and a.strategic[0].demand == 4
    assert SystemModel.from_scenario(a).n_cells == 24


@pytest.mark.parametrize(
    ("data", "field", "hint"),
    [
        ({"grid": {"rows": 0}}, "grid.rows", "greater than or equal to 1"),
        ({"uav": {"count": 9, "max_count": 8}}, "uav.count", "uav.max_count"),
        ({"strategic": [{"cell": [5, 0], "demand": 1}]}, "strategic.0.cell", "rows must be 0..4"),
        ({"channel": {"environment": "rural"}}, "channel.environment", "suburban"),
        ({"uav": {"speed_m_s": -1}}, "uav.speed_m_s", "greater than 0"),
        (
            {"mission": {"slots": 10}, "swarm": {"schedule": [{"slot": 12, "join": 1}]}},
            "swarm.schedule.0.slot",
            "0..9",
        ),
        ({"bogus": 1}, "bogus", "Extra inputs"),
    ],
)
def test_errors_name_field_and_range(data, field, hint):
    with pytest.raises(ScenarioError) as e:
        parse_scenario(data)
    text = str(e.value)
    assert field in text and hint in text


def test_validate_lists_every_problem(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("grid: {rows: 0}\nuav: {speed_m_s: 0}\nstrategic: [{cell: [9, 9], demand: 1}]\n")
    problems = scenario_problems(p)
    assert any(q.startswith("grid.rows") for q in problems)
    assert any(q.startswith("uav.speed_m_s") for q in problems)
    assert any(q.startswith("strategic.0.cell") for q in problems)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "nope.yaml")
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(ScenarioError, match="not valid json"):
        load_scenario(p)
