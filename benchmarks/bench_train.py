"""``swarmplan bench train``: training throughput of every learner on the same environment,
the planning decision time for 7 UAVs, and the time of a whole plan of the searching planners.

Prints ``{"samples_per_s": {algo: ...}, "meta_vs_ppo": x, "decision_ms_7_uav": {planner: ...},
"plan_ms": {case: {planner: ...}}, "plan_cpu_ms": {...}, "targets": ...}``. A *sample* is one
UAV decision that the learner trains on: a Gymnasium ``step`` for the Stable-Baselines3
learners, one UAV's move in one env of the batched :class:`~sim.core.SwarmBatch` for meta and
shared (the same MDP, same scenario). Each learner trains for about ``seconds`` on one torch
thread. The decision time is the median time of one ``Planner.actions`` call (every UAV's next
move) on one env with 7 UAVs, after warm-up.

``plan_ms`` is the median wall time of one whole ``Planner.plan()`` call from the start of the
frame (decision-time search included) on one torch thread, after one warm-up call, and
``plan_cpu_ms`` the process's CPU time of the same calls (on a shared machine the wall time also
counts the other processes' turns), for two cases: ``7_uav_5x5`` (the paper's scenario with 7
UAVs) and ``12_uav_12x12`` (:func:`case_12x12`).

Targets: meta >= 20x PPO's samples/s; decision <= 5 ms; pomo's plan <= 50 ms on 5x5 with 7
UAVs and <= 500 ms on 12x12 with 12 UAVs (issue 10).
"""

from __future__ import annotations

import argparse
import time

__all__ = ["register", "run"]


def _batched(algo: str, seconds: float) -> float:
    import tempfile

    from planner.baselines.meta import train_batched
    from planner.configs import MetaConfig
    from sim.config import Scenario

    # one short run to time one iteration, then a run sized to ``seconds``
    with tempfile.TemporaryDirectory() as tmp:
        cfg = MetaConfig(episodes=2, checkpoint_every=10**6)
        r = train_batched(Scenario(), cfg, algo=algo, out=tmp)
        per_it = r.wall_s / 2
        n = max(2, int(seconds / max(per_it, 1e-6)))
        r = train_batched(
            Scenario(), MetaConfig(episodes=n, checkpoint_every=10**6), algo=algo, out=tmp
        )
        return r.samples / r.wall_s


def _sb3(algo: str, seconds: float) -> float:
    from planner.baselines.sb3 import train_sb3
    from planner.configs import SB3Config
    from sim.config import Scenario

    r = train_sb3(Scenario(), SB3Config(episodes=3), algo=algo, out=None)
    per_ep = r.wall_s / 3
    n = max(3, int(seconds / max(per_ep, 1e-6)))
    r = train_sb3(Scenario(), SB3Config(episodes=n), algo=algo, out=None)
    return r.samples / r.wall_s


def _decision_ms(name: str, repeats: int = 30) -> float:
    import numpy as np

    from planner.base import SwarmState, get_planner, state_to_core
    from sim.config import Scenario

    sc = Scenario().with_uavs(7)
    p = get_planner(name, sc, **({"time_limit_s": 1.0} if name == "exact" else {}))
    times = []
    for _ in range(repeats):
        core = state_to_core(p.model, SwarmState.initial(sc))
        p.begin_frame(core)
        t0 = time.perf_counter()
        p.actions(core)
        times.append(time.perf_counter() - t0)
    return float(1000 * np.median(times[3:]))


def case_12x12():
    """12 UAVs on a 12 x 12 grid of the paper's 88 m cells, with the generator's frame rules
    (M = rows + cols + 14 = 38 slots, T_max = 200 s per 24 slots = 320 s rounded to 10 s) and
    four strategic cells of demand 3, 2, 2 and 4."""
    from sim.config import Scenario, parse_scenario

    d = Scenario().model_dump()
    d["name"] = "bench-12x12"
    d["grid"] = {"rows": 12, "cols": 12}
    d["area"] = {"width_m": 12 * 88.0, "height_m": 12 * 88.0}
    d["uav"]["count"] = 12
    d["uav"]["max_count"] = 12
    d["mission"] = {"slots": 38, "t_max_s": 320.0}
    d["strategic"] = [
        {"cell": [2, 9], "demand": 3},
        {"cell": [5, 2], "demand": 2},
        {"cell": [9, 6], "demand": 2},
        {"cell": [0, 0], "demand": 4},
    ]
    return parse_scenario(d)


def _plan_ms(name: str, scenario, repeats: int = 5) -> tuple[float, float]:
    import numpy as np

    from planner.base import SwarmState, get_planner

    p = get_planner(name, scenario)
    state = SwarmState.initial(scenario)
    p.plan(state)  # warm-up: kernels compiled, policy loaded
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        p.plan(state)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(1000 * np.median(times)), float(1000 * np.median(cpu))


def plan_times(planners: tuple[str, ...] = ("pomo", "greedy")) -> tuple[dict, dict]:
    """``{case: {planner: ms}}`` of whole plans, wall time and this process's CPU time (on a
    shared machine the wall time also counts the other processes' turns)."""
    from sim.config import Scenario

    cases = {"7_uav_5x5": Scenario().with_uavs(7), "12_uav_12x12": case_12x12()}
    wall: dict[str, dict] = {}
    cpu: dict[str, dict] = {}
    for case, sc in cases.items():
        wall[case], cpu[case] = {}, {}
        for name in planners:
            try:
                w, c = _plan_ms(name, sc)
                wall[case][name], cpu[case][name] = round(w, 2), round(c, 2)
            except Exception as err:  # noqa: BLE001 - a missing policy must not hide the others
                wall[case][name] = cpu[case][name] = f"unavailable: {err}"
    return wall, cpu


def run(
    *,
    seconds: float = 8.0,
    planners: tuple[str, ...] = ("meta", "shared", "ppo", "a2c", "dqn", "greedy", "lawnmower"),
) -> dict:
    import torch

    torch.set_num_threads(1)
    sps = {}
    for algo in ("meta", "shared"):
        sps[algo] = round(_batched(algo, seconds), 1)
    for algo in ("ppo", "a2c", "dqn"):
        sps[algo] = round(_sb3(algo, seconds), 1)
    decision: dict[str, float | str] = {}
    for name in planners:
        try:
            decision[name] = round(_decision_ms(name), 3)
        except Exception as err:  # noqa: BLE001 - a missing shipped policy must not hide the others
            decision[name] = f"unavailable: {err}"
    plan_wall, plan_cpu = plan_times()
    return {
        "samples_per_s": sps,
        "meta_vs_ppo": round(sps["meta"] / sps["ppo"], 1),
        "decision_ms_7_uav": decision,
        "plan_ms": plan_wall,
        "plan_cpu_ms": plan_cpu,
        "threads": 1,
        "targets": {
            "meta_vs_ppo": 20,
            "decision_ms_7_uav": 5,
            "plan_ms": {"7_uav_5x5": {"pomo": 50}, "12_uav_12x12": {"pomo": 500}},
        },
    }


def _main(args: argparse.Namespace) -> int:
    import os

    from sim.jsonio import dumps

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = run(seconds=args.seconds)
    if args.json:
        print(dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:20s} {v}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="samples/s of every learner and decision time for 7 UAVs")
    p.add_argument("--seconds", type=float, default=8.0, help="training time per learner (s)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_main)
