"""One job of ``swarmplan experiment heldout``: one planner on one case, replayed and scored
(:mod:`planner.experiments.heldout.run`, **One job**). The job cache's code version hashes this module and what
it imports, not the report or the command line: editing those reruns no job.
"""

from __future__ import annotations

import json
import logging
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from sim.config import Scenario, parse_scenario
from sim.jsonio import to_jsonable

if TYPE_CHECKING:
    from planner.base import Plan
    from sim.core import SwarmBatch

__all__ = ["fly_plan"]

log = logging.getLogger(__name__)


def _track_actions(plan: Plan, core: SwarmBatch) -> NDArray[np.int64]:
    """Joint moves ``(steps, U)`` read off a plan's cell sequences (UAVs without one hover)."""
    from sim.grid import ACTION_DELTAS

    by_delta = {(int(dr), int(dc)): a for a, (dr, dc) in enumerate(ACTION_DELTAS)}
    steps = max((len(u.cells) for u in plan.uavs), default=1) - 1
    out = np.zeros((max(steps, 0), core.U), dtype=np.int64)
    for u in plan.uavs:
        cells = u.cells
        for k in range(len(cells) - 1):
            d = (cells[k + 1][0] - cells[k][0], cells[k + 1][1] - cells[k][1])
            out[k, u.id] = by_delta.get(d, 0)
    return out


def fly_plan(planner: Any, scenario: Scenario, n_uav: int) -> dict[str, Any]:
    """One timed ``planner.plan()`` call from the frame's start, replayed in a SwarmBatch.

    :returns: ``{"demand_satisfaction", "coverage", "energy_j", "demand_unmet_units",
        "objective_j", "decision_ms", "extra"}``: the replay's metrics (the demand units not
        served at the frame's end among them) and J, the wall time of the plan call (ms), and
        the plan's ``extra`` entries.
    """
    from planner.base import SwarmState, state_to_core

    state = SwarmState.initial(scenario, n_uav)
    calls: list[tuple[int, NDArray[np.int64]]] = []
    inner = planner.actions

    def recording(core: Any) -> NDArray[np.int64]:
        a = inner(core)
        calls.append((id(core), np.array(a, dtype=np.int64, copy=True)))
        return a

    planner.actions = recording  # record the moves the plan() call flies (public method only)
    try:
        t0 = time.perf_counter()
        plan = planner.plan(state)
        decision_ms = 1000.0 * (time.perf_counter() - t0)
    finally:
        del planner.actions
    core = state_to_core(planner.model, state)
    if calls:  # the rollout of plan() is the last run of calls on one core
        last = calls[-1][0]
        k = len(calls)
        while k > 0 and calls[k - 1][0] == last:
            k -= 1
        moves = [a[0] for _, a in calls[k:]]
    else:  # a planner that builds its plan without actions(): follow its cell sequences
        moves = list(_track_actions(plan, core))
    ret = 0.0
    i = 0
    while not core.done[0]:
        a = moves[i] if i < len(moves) else np.zeros(core.U, dtype=np.int64)
        r, _ = core.step(np.asarray(a, dtype=np.int64).reshape(1, core.U))
        ret += float(r.sum())
        i += 1
    m = {k: float(v[0]) for k, v in core.metrics().items()}
    unmet = np.where(core.strategic[0], np.maximum(core.demand[0] - core.visits[0], 0), 0)
    if abs(m["energy_j"] - plan.predicted["energy_j"]) > 1e-6 * max(1.0, m["energy_j"]):
        log.warning(
            "%s: the replay's energy %.6g J differs from the plan's %.6g J",
            planner.name,
            m["energy_j"],
            plan.predicted["energy_j"],
        )
    return {
        "demand_satisfaction": m["demand_satisfaction"],
        "coverage": m["coverage"],
        "energy_j": m["energy_j"],
        "demand_unmet_units": int(unmet.sum()),
        "objective_j": ret,
        "decision_ms": decision_ms,
        "extra": json.loads(json.dumps(to_jsonable(plan.extra), default=str)),
    }


_warm = False


def _warm_up() -> None:
    """Load the core's compiled kernels once per process, so that no planner's ``decision_ms``
    pays for it."""
    global _warm
    if _warm:
        return
    from sim.core import SwarmBatch
    from sim.model import SystemModel

    core = SwarmBatch(SystemModel.from_scenario(Scenario()), 1)
    core.reset(n_active=2)
    core.observe()
    core.action_mask()
    core.step(np.zeros((1, core.U), dtype=np.int64))
    _warm = True


def _case_job(
    scenario: dict[str, Any],
    n_uav: int,
    algo: str,
    time_limit_s: float,
    policy_path: str | None = None,
) -> dict[str, Any]:
    """Job: one planner on one case (``policy_path``: a learned planner's policy file instead
    of its shipped one); a planner that fails records ``error``."""
    import torch

    torch.set_num_threads(1)
    from planner.base import get_planner

    sc = parse_scenario(scenario)
    _warm_up()
    kwargs: dict[str, Any] = {"time_limit_s": float(time_limit_s)}
    if policy_path is not None:
        kwargs["policy_path"] = policy_path
    try:
        planner = get_planner(algo, sc, **kwargs)
        res = fly_plan(planner, sc, n_uav)
        res["error"] = None
    except Exception as err:  # any planner failure is a result of the benchmark, not a crash
        log.info("heldout: %s on %s (U=%d) failed: %s", algo, sc.name, n_uav, err)
        res = {
            "demand_satisfaction": None,
            "coverage": None,
            "energy_j": None,
            "objective_j": None,
            "decision_ms": None,
            "extra": {},
            "error": f"{type(err).__name__}: {err}",
        }
    if algo == "exact":
        ex = res["extra"].get("exact") if isinstance(res["extra"].get("exact"), dict) else {}
        res["proof"] = {
            "optimal_proven": bool(
                ex.get("optimal_proven", res["extra"].get("optimal_proven", False))
            ),
            "bound_j": ex.get("bound_j"),
            "method": ex.get("method", res["extra"].get("method")),
        }
    return res
