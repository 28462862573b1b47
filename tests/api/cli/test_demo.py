"""``swarmplan demo --json`` end to end (the README's first command, on the embedded defaults
but with the cheap greedy planner): it says which planner flew, and the mission ends."""

from __future__ import annotations

import json

import pytest

from api.cli.demo import run_demo


@pytest.mark.timeout(400)
def test_demo_json_says_which_planner_flew(capsys):
    rc = run_demo(as_json=True, speedup=10.0, timeout_s=240.0, planner="greedy")
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["planner"] == "greedy"
    assert out["mission_id"] and out["state"] in ("completed", "failed"), out
    assert rc == (0 if out["state"] == "completed" else 1)
    assert out["uploads"] >= 3 and out["replans"] >= 1, (
        out
    )  # 4 -> 5 -> 3 UAVs: joins and a leave replan
