"""The one objective every planner optimises (docs/objective.md explains it).

:class:`sim.core.SwarmBatch` ends a frame early when the mission is complete or no UAV can
still move. The UAVs then hover for the rest of the frame, which is legal and costs
``P_oper * hover_s`` per slot (0 in the paper), but the core no longer pays the per-slot
``w_valid`` of those hovers. Without them, finishing early would *lower* the return and a
learner would learn never to finish. :func:`completion_bonus` pays them, so that the return of
every frame is the fixed-horizon objective::

    J = w_valid * (UAV-slots of the frame)  - w_penalty * blocked  - w_energy * E / e_ref
        + w_strategic * (H(D) - H(unmet))  - w_unmet * unmet  + w_coverage * covered_non_strategic

with ``H`` the harmonic numbers and ``D`` the frame's total demand (the R_Omega rewards of eq. 17
sum to ``H(D) - H(unmet)`` whatever the order of the visits).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim.core import SlotResult, SwarmBatch

__all__ = ["completion_bonus", "harmonic", "objective_terms"]


def completion_bonus(core: SwarmBatch, res: SlotResult) -> NDArray[np.float64]:
    """Per-UAV reward ``(B, U)`` of the hover slots left after an early end of the frame."""
    w = core.w
    per_slot = w.valid - w.energy * core._hover_e / core.model.energy_ref_j
    left = np.where(res.terminated, np.maximum(core.M - core.slot, 0), 0)
    return left[:, None] * per_slot * core.active


def harmonic(n: int) -> float:
    return float(np.sum(1.0 / np.arange(1, n + 1))) if n > 0 else 0.0


def objective_terms(core: SwarmBatch, b: int = 0) -> dict[str, float]:
    """The terms of J for env ``b`` at the end of its frame (fixed swarm)."""
    w = core.w
    m = core.model
    total = int(core.demand[b].sum())
    unmet = int(core.remaining_total[b])
    cov_ns = int((core.covered[b] & ~core.strategic[b]).sum())
    e = float(core.energy_j[b].sum())
    return {
        "energy_term": -w.energy * e / m.energy_ref_j,
        "blocked_term": -w.penalty * float(core.blocked_count[b].sum()),
        "strategic_term": w.strategic * (harmonic(total) - harmonic(unmet)),
        "unmet_term": -w.unmet_demand * unmet,
        "coverage_term": w.coverage * cov_ns,
    }
