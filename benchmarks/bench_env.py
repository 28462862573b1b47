"""``swarmplan bench env``: environment throughput on the default scenario with 7 UAVs.

Prints ``{"single_env_steps_per_s", "batched_uav_steps_per_s", "batch_size", "n_uav", ...}``.
A single-env step is one Gymnasium ``step`` (one UAV's move; the slot closes after the 7th);
the batched figure counts UAV moves of :class:`sim.core.SwarmBatch`, observations included.
Targets: single >= 20,000 steps/s, batched >= 1,000,000 UAV-steps/s on one core.
"""

from __future__ import annotations

import argparse
import time

__all__ = ["register", "run"]


def run(*, n_uav: int = 7, batch_size: int = 4096, seconds: float = 2.0, seed: int = 0) -> dict:
    import numpy as np

    from sim.config import Scenario
    from sim.core import SwarmBatch
    from sim.env import StrategicCoverageEnv, parallel_env
    from sim.model import SystemModel

    sc = Scenario().with_uavs(n_uav)
    rng = np.random.default_rng(seed)
    acts = rng.integers(0, 5, 1 << 20)

    env = StrategicCoverageEnv(scenario=sc)
    env.reset(seed=seed)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(1000):
            _, _, te, tr, _ = env.step(acts[n & 0xFFFFF])
            n += 1
            if te or tr:
                env.reset()
    single = n / (time.perf_counter() - t0)

    penv = parallel_env(scenario=sc)
    penv.reset(seed=seed)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(200):
            penv.step({a: int(acts[(n * 8 + i) & 0xFFFFF]) for i, a in enumerate(penv.agents)})
            n += 1
            if not penv.agents:
                penv.reset()
    parallel = n / (time.perf_counter() - t0)

    batch = SwarmBatch(SystemModel.from_scenario(sc), batch_size, n_slots=n_uav)
    batch.reset(list(range(batch_size)))
    obs = np.empty((batch_size, n_uav, 7, sc.grid.rows, sc.grid.cols), dtype=np.float32)
    pool = rng.integers(0, 5, (16, batch_size, n_uav))
    moves, slots, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        live = int(batch.active[~batch.done].sum())
        batch.step(pool[slots % 16])
        batch.observe(obs)
        moves += live
        slots += 1
        if batch.done.all():
            batch.reset()
    batched = moves / (time.perf_counter() - t0)
    return {
        "single_env_steps_per_s": round(single, 1),
        "batched_uav_steps_per_s": round(batched, 1),
        "batch_size": batch_size,
        "n_uav": n_uav,
        "parallel_env_slots_per_s": round(parallel, 1),
        "targets": {"single_env_steps_per_s": 20_000, "batched_uav_steps_per_s": 1_000_000},
    }


def _main(args: argparse.Namespace) -> int:
    import os

    from sim.jsonio import dumps

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    out = run(n_uav=args.uavs, batch_size=args.batch_size, seconds=args.seconds)
    print(dumps(out, indent=None if args.json else 2))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("env", help="environment steps per second (single and batched)")
    p.add_argument("--uavs", type=int, default=7, help="UAVs in the swarm (default 7)")
    p.add_argument("--batch-size", type=int, default=4096, help="envs in the batched form")
    p.add_argument("--seconds", type=float, default=2.0, help="time spent on each measurement")
    p.add_argument("--json", action="store_true", help="one-line JSON")
    p.set_defaults(func=_main)
