"""``swarmplan demo`` end to end: the README's first command as a new user runs it (default
planner, a fresh numba cache), and the exit code and line of a mission that ends short."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from api.cli.demo import report


@pytest.mark.slow
@pytest.mark.timeout(500)
def test_the_readme_demo_passes_with_an_empty_numba_cache(tmp_path):
    """A fresh clone has no compiled kernels: the first plan compiles them (~15 s on 2 cores),
    which the demo used to give up on after 10 s (``ReadTimeout``). Run as the README does, with
    an empty ``NUMBA_CACHE_DIR``: it completes, serves all demand and exits 0."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    proc = subprocess.run(
        [sys.executable, "-m", "api.cli", "demo", "--json"],
        env=env,
        capture_output=True,
        text=True,
        timeout=480,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, (proc.stdout[-2000:], proc.stderr[-2000:])
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["planner"] == "pomo" and out["state"] == "completed", out
    assert out["demand_satisfaction"] == 1.0
    # 4 -> 5 -> 3 UAVs: each change replanned, or kept a plan that serves at least as much
    assert out["replans"] + len(out["declined_replans"]) >= 3, out
    assert any((tmp_path / "numba").rglob("*.nbi")), "the kernels were not compiled afresh"


def _out(state: str, reason: str) -> dict:
    return {
        "mission_id": "m1",
        "state": state,
        "reason": reason,
        "planner": "pomo",
        "demand_satisfaction": 0.5,
        "coverage": 0.9,
        "energy_j": 1000.0,
        "energy_strategic_j": 400.0,
        "energy_non_strategic_j": 600.0,
        "replans": 1,
        "replan_reasons": ["vehicle 2 left"],
        "replan_upload_latency_s": [0.3],
        "declined_replans": [],
        "uploads": 5,
        "events": 20,
        "wall_s": 30.0,
    }


@pytest.mark.parametrize("as_json", [False, True])
def test_a_demo_mission_that_ends_short_exits_1_with_a_line(capsys, as_json):
    why = "3 demand units unmet in (2, 3) x3: vehicle 2 left the swarm (low_battery)"
    assert report(_out("incomplete", why), as_json=as_json) == 1
    err = capsys.readouterr().err
    assert err.strip().splitlines()[-1] == (
        f"swarmplan: demo: the mission ended incomplete, not completed: {why}"
    )
    assert report(_out("completed", "every strategic demand met"), as_json=as_json) == 0
    assert "not completed" not in capsys.readouterr().err
