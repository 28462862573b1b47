"""``swarmplan experiment paper``: the paper's figures 1-6, the energy optimality gap to
``exact``, and meta-RL's return after 0, 1 and K adaptation steps.

Every learner (meta, ppo, a2c, dqn, shared) is trained from scratch once per seed on the
paper's scenario (the task distribution of :mod:`planner.baselines.meta` for meta/shared; swarm sizes
3..7 on the paper's layout for the SB3 baselines) and then:

* **evaluated** with its deterministic planner on the paper's scenario for U = 4..7: demand
  satisfaction, energy on strategic and non-strategic cells, the return J, and the optimality
  gap ``(E - E_exact) / E_exact`` of the energy;
* **re-adapted** while the swarm changes 4 -> 5 -> 3 (``phase_episodes`` frames each): the SB3
  learners keep learning; meta re-adapts from its meta-weights with one inner step per frame
  on each of the first ``READAPT_STEPS`` frames after each change; shared is used as it is.
  ``readaptation_episodes`` counts the frames after a change until the 5-frame moving average
  of the *gain* (return minus the return of hovering all frame with that swarm size, which
  removes the constant ``w_valid n M``) is back at 90 % of its mean over the last 10 frames
  before the change (1 when there was no gain to recover);
* ``episodes_to_converge``: frames of training until the moving average of the training return
  is 95 % of the way from its first to its final value (final: mean of the last 10 %). For
  meta/shared a training iteration flies ``tasks_per_batch * envs_per_task * (K + 1)`` frames.

The classical planners and exact are deterministic: their per-seed arrays repeat one value.
Results are per-seed arrays with IQM and a 95 % bootstrap CI (:mod:`planner.experiments.stats`).
This module is the front: :func:`run_paper` runs the jobs (one per learner and seed, one per
fixed planner; :mod:`planner.experiments.paper.jobs`) through :mod:`planner.experiments.jobs` (their cache in
``out/jobs``, a local process pool or Ray) and hands their results to the report
(:mod:`planner.experiments.paper.report`: aggregation, figures, Markdown).
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

from planner.experiments.jobs import Job, JobCache, run_jobs
from planner.experiments.paper.jobs import (
    LEARNERS,
    SCALES,
    episodes_to_converge,
    fixed_job,
    learner_job,
)
from planner.experiments.paper.report import (
    assemble,
    figures,
    readaptation_episodes,
    render_markdown,
)
from sim.jsonio import to_jsonable

__all__ = [
    "run_paper",
    "render_markdown",
    "SCALES",
    "episodes_to_converge",
    "readaptation_episodes",
]

log = logging.getLogger(__name__)


def run_paper(
    *,
    seeds: int,
    scale: str,
    out: Path,
    progress: bool = False,
    workers: int = 2,
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Run the experiment and write ``out/results.json`` and the six figures.

    :param workers: local processes (or the CPUs of a private Ray, ``ray_address="local"``).
    :param ray_address: ``None``: the local process pool; else run every job as a Ray task
        (see :func:`planner.experiments.jobs.run_jobs`).
    """
    if scale not in SCALES:
        from sim.errors import SwarmplanError

        raise SwarmplanError(f"--scale {scale!r} is unknown; choose smoke, full or equal")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    specs = [("fixed", a, 0) for a in ("exact", "greedy", "lawnmower")]
    specs += [("learn", a, s) for s in range(seeds) for a in LEARNERS]
    jobs = [
        Job(f"{scale}__{a}__{s}", fixed_job, {"algo": a, "scale": scale})
        if kind == "fixed"
        else Job(f"{scale}__{a}__{s}", learner_job, {"algo": a, "seed": s, "scale": scale})
        for kind, a, s in specs
    ]
    # finished jobs of an interrupted run of the same scale are reused from out/jobs
    done = run_jobs(
        jobs,
        cache=JobCache(out / "jobs"),
        workers=workers,
        ray_address=ray_address,
        progress=f"experiment paper ({scale})" if progress else None,
    )
    results: dict[tuple[str, int], dict[str, Any]] = {
        (a, s): done[job.key] for (_, a, s), job in zip(specs, jobs, strict=True)
    }
    doc = assemble(results, seeds=seeds, scale=scale)
    doc["wall_s"] = time.perf_counter() - t0
    doc["figures"] = figures(results, doc, seeds=seeds, out=out)
    (out / "results.json").write_text(json.dumps(to_jsonable(doc), indent=2))
    (out / "results.md").write_text(render_markdown(doc))
    return doc
