import json

import pytest

from api.cli import main
from planner.base import get_planner
from sim.config import Scenario

from .helpers import assert_legal

PLAN_KEYS = {"algo", "n_uav", "grid", "strategic", "uavs", "predicted", "decision_ms"}
PREDICTED = {
    "demand_satisfaction",
    "coverage",
    "energy_j",
    "energy_strategic_j",
    "energy_non_strategic_j",
    "completion_time_s",
}
LEARNED = ["meta", "shared", "ppo", "a2c", "dqn"]


@pytest.mark.parametrize("algo", ["greedy", "lawnmower", *LEARNED])
def test_plan_json(algo, capsys):
    assert main(["plan", "--algo", algo, "--uavs", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert PLAN_KEYS <= set(out)
    assert set(out["predicted"]) == PREDICTED
    assert out["algo"] == algo and out["n_uav"] == 5 and out["grid"] == [5, 5]
    assert out["strategic"][0] == {"cell": [1, 3], "demand": 3}
    assert [u["cells"][0] for u in out["uavs"]] == [[4, 0], [4, 1], [4, 2], [4, 3], [4, 4]]


def test_plan_bad_input_is_one_line(capsys):
    assert main(["plan", "--algo", "nope", "--uavs", "3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown" in err
    assert main(["plan", "--algo", "greedy", "--uavs", "0"]) == 2


def _one_line_error(capsys, argv) -> str:
    rc = main(argv)  # an exception out of main (a traceback on the command line) fails the test
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("swarmplan: error: "), err
    return lines[0]


def test_train_and_experiment_refuse_out_of_range_flags(tmp_path, capsys):
    # issue 13 (numeric flags): train --seed -1 and experiment paper --seeds 0 were tracebacks,
    # train --episodes 0 wrote an empty run, --workers -1 ran as 0
    out = str(tmp_path / "runs")
    line = _one_line_error(
        capsys,
        [
            "train",
            "--algo",
            "meta",
            "--episodes",
            "0",
            "--seed",
            "-1",
            "--out",
            out,
            "--no-progress",
        ],
    )
    assert "--episodes" in line and "--seed" in line
    assert not (tmp_path / "runs").exists()
    line = _one_line_error(
        capsys,
        [
            "experiment",
            "paper",
            "--seeds",
            "0",
            "--workers",
            "-1",
            "--out",
            str(tmp_path / "ex"),
            "--no-progress",
        ],
    )
    assert "--seeds" in line and "--workers" in line
    line = _one_line_error(
        capsys,
        [
            "experiment",
            "heldout",
            "--scale",
            "smoke",
            "--cases",
            "0",
            "--algos",
            "greedy",
            "--workers",
            "-1",
            "--out",
            str(tmp_path / "ho"),
            "--no-progress",
        ],
    )
    assert "--workers" in line


@pytest.mark.parametrize("algo", LEARNED)
@pytest.mark.parametrize("n_uav", [3, 7])
def test_shipped_policies_plan_legally_and_fast(algo, n_uav):
    sc = Scenario().with_uavs(n_uav)
    plan = get_planner(algo, sc).plan()
    assert_legal(plan)
    assert plan.decision_ms < 50  # the 5 ms target is measured by `swarmplan bench train`
    again = get_planner(algo, sc).plan()
    assert again.uavs == plan.uavs  # deterministic


def test_train_cli_writes_a_run(tmp_path, capsys):
    rc = main(
        ["train", "--algo", "shared", "--episodes", "2", "--seed", "1", "--out", str(tmp_path), "--no-progress",
         "--tasks-per-batch", "2", "--envs-per-task", "2"]
    )  # fmt: skip
    assert rc == 0
    (run,) = tmp_path.iterdir()
    assert run.name.startswith("paper__shared__1__")
    assert {p.name for p in run.iterdir()} >= {"metrics.csv", "checkpoint.pt", "policy.pt"}
    rc = main(["train", "--algo", "shared", "--episodes", "3", "--seed", "1", "--out", str(tmp_path), "--resume",
               "--no-progress", "--tasks-per-batch", "2", "--envs-per-task", "2"])  # fmt: skip
    assert rc == 0 and len(list(tmp_path.iterdir())) == 1
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 3
