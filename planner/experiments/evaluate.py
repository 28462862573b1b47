"""Evaluate planners on the objective of :mod:`planner.objective` with the batched core."""

from __future__ import annotations

import numpy as np

from planner.base import Planner
from sim.config import Scenario
from sim.core import SwarmBatch
from sim.model import SystemModel

__all__ = ["evaluate_planner"]


def evaluate_planner(
    planner: Planner, scenario: Scenario, n_uav: int, *, n_envs: int = 1
) -> dict[str, float]:
    """One frame of ``n_envs`` envs of ``scenario`` with ``n_uav`` UAVs flown by ``planner``;
    the mean of :meth:`SwarmBatch.metrics` plus ``return`` (the objective J)."""
    model = planner.model if planner.scenario == scenario else SystemModel.from_scenario(scenario)
    core = SwarmBatch(model, n_envs)
    core.reset(n_active=n_uav)
    planner.begin_frame(core)
    ret = np.zeros(n_envs)
    while not core.done.all():
        r, res = core.step(planner.actions(core))
        ret += r.sum(axis=1)
    out = {k: float(v.mean()) for k, v in core.metrics().items()}
    out["return"] = float(ret.mean())
    return out
