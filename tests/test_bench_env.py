"""`swarmplan bench env` runs and prints the keys the issue names (speed is not asserted here)."""

import json

from api.cli import main


def test_bench_env_json(capsys):
    assert main(["bench", "env", "--json", "--seconds", "0.05", "--batch-size", "64"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"single_env_steps_per_s", "batched_uav_steps_per_s", "batch_size", "n_uav"} <= set(out)
    assert out["n_uav"] == 7 and out["batch_size"] == 64
    assert out["single_env_steps_per_s"] > 0 and out["batched_uav_steps_per_s"] > 0
