"""The example scenarios in scenarios/ stay valid, and paper.yaml is the built-in default."""

from pathlib import Path

import pytest

from sim.config import Scenario, load_scenario, scenario_problems

FILES = sorted((Path(__file__).resolve().parents[2] / "scenarios").glob("*.yaml"))


@pytest.mark.parametrize("path", FILES, ids=[p.name for p in FILES])
def test_example_is_valid(path):
    assert scenario_problems(path) == []


def test_paper_yaml_is_the_default():
    path = next(p for p in FILES if p.name == "paper.yaml")
    assert load_scenario(path) == Scenario()
