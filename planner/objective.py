"""The one objective every planner optimises (docs/objective.md explains it).

Every frame's return of :class:`sim.core.SwarmBatch` (its early-end bonus included) is the
fixed-horizon objective::

    J = w_valid * (UAV-slots of the frame)  - w_penalty * blocked  - w_energy * E / e_ref
        + w_strategic * (H(D) - H(unmet))  - w_unmet * unmet  + w_coverage * covered_non_strategic

with ``H`` the harmonic numbers and ``D`` the frame's total demand (the R_Omega rewards of eq. 17
sum to ``H(D) - H(unmet)`` whatever the order of the visits).
"""

from __future__ import annotations

import numpy as np

from sim.core import SwarmBatch

__all__ = ["harmonic", "objective_terms"]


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
