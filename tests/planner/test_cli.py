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
