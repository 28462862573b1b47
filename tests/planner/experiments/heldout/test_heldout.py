"""``swarmplan experiment heldout``: the schema, a folder of scenario files, a failing planner
recorded as an error, the job cache, one scoring for every planner, and Ray = local engine."""

import json
import shutil

import numpy as np
import pytest
import yaml

from api.cli import main
from planner.base import Planner, get_planner, register_planner
from planner.experiments.evaluate import evaluate_planner
from planner.experiments.heldout.run import (
    CASE_KEYS,
    SUMMARY_KEYS,
    file_cases,
    fly_plan,
    generated_cases,
    run_heldout,
)
from sim.generator import EVAL_SEED_BASE, generate_scenario

SMALL = {"side": (4, 4), "uavs": (3, 3)}


@register_planner("test-broken")
class BrokenPlanner(Planner):
    """A planner that cannot run any case."""

    def actions(self, core):
        raise RuntimeError("this planner is broken on purpose")


def _numbers(doc):
    """results.json without the wall times."""
    return {
        "cases": [{k: v for k, v in c.items() if k != "decision_ms"} for c in doc["cases"]],
        "summary": doc["summary"],
    }


def _check_schema(doc, algos):
    assert set(doc) == {"cases", "summary"}
    for c in doc["cases"]:
        assert tuple(c) == CASE_KEYS
        assert c["algo"] in algos
    assert list(doc["summary"]) == algos
    for a, s in doc["summary"].items():
        assert tuple(s) == SUMMARY_KEYS
        rows = [c for c in doc["cases"] if c["algo"] == a]
        assert s["failures"] == sum(c["error"] is not None for c in rows)
        if s["failures"] < len(rows):
            lo, mid, hi = s["p_improvement_over_greedy"]
            assert 0.0 <= lo <= mid <= hi <= 1.0


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_smoke_cli_schema_errors_and_cache(tmp_path):
    out = tmp_path / "ho"
    argv = ["experiment", "heldout", "--scale", "smoke", "--cases", "2", "--seed", "0"]
    argv += ["--algos", "greedy,lawnmower,exact,ppo", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    doc = json.loads((out / "results.json").read_text())
    algos = ["greedy", "lawnmower", "exact", "ppo"]
    _check_schema(doc, algos)
    assert len(doc["cases"]) == 2 * len(algos)
    assert {c["scenario"] for c in doc["cases"]} == {
        f"gen-{EVAL_SEED_BASE}",
        f"gen-{EVAL_SEED_BASE + 1}",
    }
    for c in doc["cases"]:
        case = generate_scenario(int(c["scenario"][4:]), side=(4, 5), uavs=(3, 4))
        assert c["grid"] == [case.grid.rows, case.grid.cols] and c["n_uav"] == case.uav.count
        exact = next(
            e for e in doc["cases"] if e["scenario"] == c["scenario"] and e["algo"] == "exact"
        )
        assert c["optimum_j"] == exact["objective_j"]
        if c["error"] is None:
            assert 0.0 <= c["demand_satisfaction"] <= 1.0 and c["decision_ms"] > 0
    # the shipped ppo policy is tied to the paper's 5 x 5 grid: on another grid it is an error
    ppo = [c for c in doc["cases"] if c["algo"] == "ppo"]
    for c in ppo:
        if c["grid"] != [5, 5]:
            assert "5x5" in c["error"] and c["objective_j"] is None
    assert doc["summary"]["exact"]["iqm_j_gap_to_optimum"] == 0.0
    assert doc["summary"]["exact"]["iqm_energy_ratio_to_optimum"] == 1.0
    assert doc["summary"]["greedy"]["p_improvement_over_greedy"] == [0.5, 0.5, 0.5]
    md = (out / "results.md").read_text()
    for a in algos:
        assert f"| {a} |" in md
    run = json.loads((out / "run.json").read_text())
    assert run["n_cases"] == 2 and run["engine"] == "local"
    # a rerun takes every job from the cache: the same file, byte for byte
    first = (out / "results.json").read_text()
    n_jobs = len(list((out / "jobs").glob("*.json")))
    assert n_jobs == 2 * len(algos)
    assert main(argv) == 0
    assert (out / "results.json").read_text() == first


def test_folder_of_scenario_files_and_a_broken_planner(tmp_path):
    folder = tmp_path / "cases"
    folder.mkdir()
    a = generate_scenario(3, **SMALL, max_events=0)
    b = generate_scenario(4, **SMALL)
    (folder / "alpha.yaml").write_text(yaml.safe_dump(json.loads(a.model_dump_json())))
    (folder / "beta.json").write_text(b.model_dump_json())
    (folder / "notes.txt").write_text("not a case")
    doc = run_heldout(
        cases=file_cases(folder),
        algos=["greedy", "test-broken"],
        time_limit_s=1.0,
        out=tmp_path / "out",
        workers=0,  # in this process: the test's planner is registered here only
    )
    _check_schema(doc, ["greedy", "test-broken"])
    assert [(c["scenario"], c["algo"]) for c in doc["cases"]] == [
        ("alpha", "greedy"),
        ("alpha", "test-broken"),
        ("beta", "greedy"),
        ("beta", "test-broken"),
    ]
    assert [c["n_uav"] for c in doc["cases"]] == [a.uav.count] * 2 + [b.uav.count] * 2
    broken = [c for c in doc["cases"] if c["algo"] == "test-broken"]
    assert all("broken on purpose" in c["error"] for c in broken)
    assert doc["summary"]["test-broken"]["failures"] == 2
    assert doc["summary"]["test-broken"]["iqm_satisfaction"] is None
    assert all(c["error"] is None for c in doc["cases"] if c["algo"] == "greedy")
    assert doc["summary"]["greedy"]["failures"] == 0


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    base = ["experiment", "heldout", "--out", str(tmp_path / "o"), "--no-progress"]
    assert main(base + ["--scenarios", str(tmp_path / "nowhere")]) == 2
    assert "--scenarios" in capsys.readouterr().err
    assert main(base + ["--cases", "1", "--algos", "greedy,nosuch"]) == 2
    assert "--algos: nosuch" in capsys.readouterr().err
    assert main(base + ["--cases", "1", "--ray-address", "not an address"]) == 2
    assert "--ray-address" in capsys.readouterr().err
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.yaml").write_text("uav: {count: 0}\n")
    assert main(base + ["--scenarios", str(bad)]) == 2
    assert "uav.count" in capsys.readouterr().err


def test_one_scoring_for_every_planner_joins_included():
    cases = [c for c in generated_cases(12, seed=50, **SMALL) if c.scenario.swarm.schedule][:3]
    assert cases
    for case in cases:
        for algo in ("greedy", "lawnmower"):
            got = fly_plan(get_planner(algo, case.scenario), case.scenario, case.n_uav)
            ref = evaluate_planner(get_planner(algo, case.scenario), case.scenario, case.n_uav)
            assert got["objective_j"] == pytest.approx(ref["return"], abs=1e-9)
            assert got["energy_j"] == pytest.approx(ref["energy_j"], abs=1e-6)
            assert got["decision_ms"] > 0


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_ray_engine_gives_the_local_numbers(tmp_path):
    """One local Ray session. exact stops at a wall-clock limit, so its plan depends on the
    machine's speed whatever the engine: as in any rerun, its solutions come from the job cache
    (solved once per case); every other job runs again as a Ray task."""
    ray = pytest.importorskip("ray", reason="ray is not installed (pip install 'swarmplan[ray]')")
    cases = generated_cases(2, seed=7, **SMALL)
    kw = {"cases": cases, "algos": ["greedy", "lawnmower", "exact"], "time_limit_s": 1.0}
    local = run_heldout(**kw, out=tmp_path / "local", workers=2)
    (tmp_path / "ray" / "jobs").mkdir(parents=True)
    copied = set()
    for f in (tmp_path / "local" / "jobs").glob("*__exact__*.json"):
        shutil.copy(f, tmp_path / "ray" / "jobs" / f.name)
        copied.add(f.name)
    assert len(copied) == 2
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = run_heldout(**kw, out=tmp_path / "ray", ray_address="local")
    finally:
        ray.shutdown()
    assert _numbers(remote) == _numbers(local)
    ran = {f.name for f in (tmp_path / "ray" / "jobs").glob("*.json")} - copied
    assert len(ran) == 2 * 2  # greedy and lawnmower of both cases were run by Ray
    run = json.loads((tmp_path / "ray" / "run.json").read_text())
    assert run["engine"] == "ray (local)"
    assert np.isfinite([c["objective_j"] for c in remote["cases"]]).all()


def test_generator_cap_is_exacts_cap():
    import planner.exact.planner as exact
    from sim.generator import EXACT_MAX_SIZE

    if not hasattr(exact, "DEFAULT_MAX_SIZE"):
        pytest.skip("this exact planner has no size cap")
    assert EXACT_MAX_SIZE == exact.DEFAULT_MAX_SIZE


def test_summary_hand_computed():
    from planner.experiments.heldout.run import summarize_cases

    def ok(j, e, sat=1.0):
        return {"objective_j": j, "energy_j": e, "demand_satisfaction": sat, "error": None}

    bad = {"objective_j": None, "energy_j": None, "demand_satisfaction": None, "error": "X: no"}
    res = {
        (0, "exact"): ok(100.0, 50.0),
        (0, "greedy"): ok(90.0, 60.0),
        (0, "mine"): ok(95.0, 40.0, 0.5),
        (1, "exact"): bad,  # no optimum here: the case scores satisfaction and P only
        (1, "greedy"): ok(10.0, 10.0),
        (1, "mine"): ok(10.0, 20.0, 0.25),
        (2, "exact"): ok(-50.0, 10.0),
        (2, "greedy"): ok(-60.0, 10.0),
        (2, "mine"): bad,
    }
    s = summarize_cases(res, n_cases=3, algos=["mine", "greedy"])
    mine = s["mine"]
    assert mine["failures"] == 1
    assert mine["iqm_satisfaction"] == pytest.approx(0.375)  # (0.5 + 0.25) / 2
    assert mine["worst_satisfaction"] == 0.25
    assert mine["iqm_energy_ratio_to_optimum"] == pytest.approx(0.8)  # 40 / 50, case 0 only
    assert mine["iqm_j_gap_to_optimum"] == pytest.approx(0.05)  # (100 - 95) / 100
    lo, mid, hi = mine["p_improvement_over_greedy"]
    assert mid == pytest.approx(0.75)  # a win (95 > 90) and a tie (10 = 10)
    assert 0.5 <= lo <= mid <= hi <= 1.0
    g = s["greedy"]
    assert g["failures"] == 0
    # gaps: (100 - 90) / 100 = 0.1 and (-50 - -60) / 50 = 0.2
    assert g["iqm_j_gap_to_optimum"] == pytest.approx(0.15)
    assert g["iqm_energy_ratio_to_optimum"] == pytest.approx((1.2 + 1.0) / 2)


def test_training_seeds_fly_each_policy_file_and_summarize_over_seeds(tmp_path, capsys):
    import torch

    from planner.baselines.learned import shipped_policy_path

    shipped = shipped_policy_path("pomo")
    blob = torch.load(shipped, map_location="cpu", weights_only=True)
    blob["config"] = {**blob["config"], "seed": 7}  # the same weights, saved as seed 7's run
    other = tmp_path / "seed7.pt"
    torch.save(blob, other)
    out = tmp_path / "o"
    argv = ["experiment", "heldout", "--cases", "2", "--algos", "greedy", "--time-limit-s", "2"]
    argv += ["--workers", "0", "--no-progress", "--out", str(out)]
    assert main(argv + ["--policies", f"pomo={shipped},{other}"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["summary"]) == {"greedy", "pomo#0", "pomo#7"}
    rows = {(c["scenario"], c["algo"]): c for c in doc["cases"]}
    for name in {c["scenario"] for c in doc["cases"]}:  # same weights: the same plans
        assert rows[(name, "pomo#0")]["objective_j"] == rows[(name, "pomo#7")]["objective_j"]
    seeds = doc["training_seeds"]["pomo"]
    assert seeds["seeds"] == ["pomo#0", "pomo#7"]
    sat = seeds["iqm_satisfaction"]
    assert sat["per_seed"] == [doc["summary"][n]["iqm_satisfaction"] for n in seeds["seeds"]]
    assert seeds["p_improvement_over_greedy"]["per_seed"] == [
        doc["summary"][n]["p_improvement_over_greedy"][1] for n in seeds["seeds"]
    ]
    assert "over 2 training seeds" in (out / "results.md").read_text()
    run = json.loads((out / "run.json").read_text())
    assert run["policies"]["pomo#7"] == str(other.resolve())
    # bad input: one line naming the flag, and nothing written
    bad = tmp_path / "bad"
    assert main(argv[:-1] + [str(bad), "--policies", "pomo=" + str(tmp_path / "no.pt")]) == 2
    assert "--policies" in capsys.readouterr().err and not bad.exists()
    assert main(argv[:-1] + [str(bad), "--policies", "nosuch=" + str(other)]) == 2
    assert "--policies: 'nosuch' is not a planner" in capsys.readouterr().err


def test_seed_summary_hand_computed():
    from types import SimpleNamespace

    from planner.experiments.heldout.report import summarize_seeds

    def s(sat, p):
        return {
            "iqm_satisfaction": sat,
            "worst_satisfaction": sat,
            "iqm_energy_ratio_to_optimum": 1.0,
            "iqm_j_gap_to_optimum": 0.0,
            "p_improvement_over_greedy": [p - 0.1, p, p + 0.1],
            "iqm_energy_ratio_both_served": 1.0,
            "max_units_below_optimum": 0.0,
        }

    summary = {f"a#{k}": s(v, p) for k, v, p in ((0, 0.9, 0.5), (1, 1.0, 0.9), (2, 0.8, 0.7))}
    summary["a#3"] = s(1.0, 1.0)
    variants = [SimpleNamespace(algo="a", name=f"a#{k}") for k in range(4)]
    out = summarize_seeds(summary, variants)["a"]
    assert out["seeds"] == ["a#0", "a#1", "a#2", "a#3"]
    # IQM of 4 values drops one at each end: mean(0.9, 1.0) and mean(0.7, 0.9)
    assert out["iqm_satisfaction"]["iqm"] == pytest.approx(0.95)
    assert out["p_improvement_over_greedy"]["iqm"] == pytest.approx(0.8)
    lo, hi = out["iqm_satisfaction"]["ci95"]
    assert 0.8 <= lo <= 0.95 <= hi <= 1.0


def test_units_below_the_optimum_and_energy_where_both_serve_all():
    from planner.experiments.heldout.run import summarize_cases

    def ok(j, e, sat, unmet=0):
        return {
            "objective_j": j,
            "energy_j": e,
            "demand_satisfaction": sat,
            "demand_unmet_units": unmet,
            "error": None,
        }

    res = {
        (0, "exact"): ok(100.0, 50.0, 1.0),
        (0, "greedy"): ok(90.0, 60.0, 1.0),
        (0, "mine"): ok(95.0, 40.0, 1.0),  # both serve all: E ratio 0.8 counts
        (1, "exact"): ok(100.0, 50.0, 0.9, unmet=1),
        (1, "greedy"): ok(90.0, 60.0, 1.0),
        (1, "mine"): ok(95.0, 100.0, 0.75, unmet=3),  # 2 units more unserved; E ratio left out
    }
    s = summarize_cases(res, n_cases=2, algos=["mine"])["mine"]
    assert s["iqm_energy_ratio_both_served"] == pytest.approx(0.8)
    assert s["iqm_energy_ratio_to_optimum"] == pytest.approx(1.4)
    assert s["max_units_below_optimum"] == pytest.approx(2.0)


def test_cases_proven_within_one_percent_by_exact_s_bound():
    from planner.experiments.heldout.run import summarize_cases

    def ok(j, bound=None, proof=True):
        r = {"objective_j": j, "energy_j": 1.0, "demand_satisfaction": 1.0, "error": None}
        if bound is not None or proof:
            r["proof"] = {"bound_j": bound}
        return r

    res = {
        (0, "exact"): ok(100.0, bound=101.0),
        (0, "greedy"): ok(90.0),
        (0, "mine"): ok(100.5),  # (101 - 100.5) / 101 <= 1 %: proven
        (1, "exact"): ok(100.0, bound=110.0),
        (1, "greedy"): ok(90.0),
        (1, "mine"): ok(100.0),  # 9.1 % to the bound: not proven, whatever the optimum is
        (2, "exact"): ok(50.0),  # no bound in the time limit: not counted
        (2, "greedy"): ok(40.0),
        (2, "mine"): ok(50.0),
    }
    s = summarize_cases(res, n_cases=3, algos=["mine"])["mine"]
    assert s["cases_with_bound"] == 2 and s["proven_within_1pct"] == 1
    assert s["iqm_j_gap_to_bound"] == pytest.approx((0.5 / 101 + 10 / 110) / 2)
    # results.json rows keep the bound at the top level (benchmarks.heldout_targets)
    row = {k: v for k, v in res[(0, "exact")].items() if k != "proof"} | {"bound_j": 101.0}
    res2 = dict(res) | {(0, "exact"): row}
    assert summarize_cases(res2, n_cases=3, algos=["mine"])["mine"]["proven_within_1pct"] == 1
