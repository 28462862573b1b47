"""``swarmplan bench train``: training throughput of every learner on the same environment,
and the planning decision time for 7 UAVs.

Prints ``{"samples_per_s": {algo: ...}, "meta_vs_ppo": x, "decision_ms_7_uav": {planner: ...},
"targets": ...}``. A *sample* is one UAV decision that the learner trains on: a Gymnasium
``step`` for the Stable-Baselines3 learners, one UAV's move in one env of the batched
:class:`~sim.core.SwarmBatch` for meta and shared (the same MDP, same scenario). Each learner
trains for about ``seconds`` on one torch thread. The decision time is the median time of one
``Planner.actions`` call (every UAV's next move) on one env with 7 UAVs, after warm-up.
Targets: meta >= 20x PPO's samples/s; decision <= 5 ms.
"""

from __future__ import annotations

import argparse
import time

__all__ = ["register", "run"]


def _batched(algo: str, seconds: float) -> float:
    import tempfile

    from planner.configs import MetaConfig
    from planner.meta import train_batched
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
    from planner.configs import SB3Config
    from planner.sb3 import train_sb3
    from sim.config import Scenario

    r = train_sb3(Scenario(), SB3Config(episodes=3), algo=algo, out=None)
    per_ep = r["wall_s"] / 3
    n = max(3, int(seconds / max(per_ep, 1e-6)))
    r = train_sb3(Scenario(), SB3Config(episodes=n), algo=algo, out=None)
    return r["samples"] / r["wall_s"]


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
    decision = {}
    for name in planners:
        try:
            decision[name] = round(_decision_ms(name), 3)
        except Exception as err:  # noqa: BLE001 - a missing shipped policy must not hide the others
            decision[name] = f"unavailable: {err}"
    return {
        "samples_per_s": sps,
        "meta_vs_ppo": round(sps["meta"] / sps["ppo"], 1),
        "decision_ms_7_uav": decision,
        "threads": 1,
        "targets": {"meta_vs_ppo": 20, "decision_ms_7_uav": 5},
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
