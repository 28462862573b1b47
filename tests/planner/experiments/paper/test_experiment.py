"""The smoke experiment end to end (the one slow test; two to three minutes on 2 idle cores)."""

import json

import pytest

from api.cli import main

ALGOS = {"meta", "ppo", "a2c", "dqn", "shared", "pomo", "greedy", "lawnmower", "exact"}
FIGURES = {
    "fig1_visits_heatmap.png",
    "fig2_adaptivity.png",
    "fig3_energy_strategic.png",
    "fig4_energy_non_strategic.png",
    "fig5_demand_satisfaction.png",
    "fig6_convergence.png",
}


@pytest.mark.slow
# 15 jobs (3 fixed planners, 6 learners x 2 seeds): about 150 s of the 2 cores when they are idle;
# the full suite runs beside other jobs on them, which triples that (issue 13: 180 s timed out)
@pytest.mark.timeout(900)
def test_experiment_paper_smoke(tmp_path):
    assert (
        main(
            [
                "experiment",
                "paper",
                "--seeds",
                "2",
                "--scale",
                "smoke",
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 0
    )
    doc = json.loads((tmp_path / "results.json").read_text())
    assert set(doc["algorithms"]) == ALGOS
    assert FIGURES <= {p.name for p in tmp_path.iterdir()}
    for algo, entry in doc["algorithms"].items():
        for n in ("4", "5", "6", "7"):
            cell = entry["by_uavs"][n]
            for key in (
                "satisfaction",
                "energy_strategic_j",
                "energy_non_strategic_j",
                "optimality_gap",
            ):
                assert len(cell[key]["per_seed"]) == 2
                lo, hi = cell[key]["ci95"]
                assert lo <= cell[key]["iqm"] <= hi
        if algo in ("meta", "ppo", "a2c", "dqn", "shared", "pomo"):
            assert len(entry["episodes_to_converge"]["per_seed"]) == 2
            assert min(entry["train_samples"]["per_seed"]) > 0
            assert set(entry["readaptation_episodes"]) == {"4->5", "5->3"}
    assert doc["algorithms"]["exact"]["by_uavs"]["4"]["optimality_gap"]["iqm"] == 0.0
    assert doc["meta_adaptation"]["steps"] == [0, 1, 2]
