"""``swarmplan experiment heldout``: every planner on layouts it never saw, against ``exact``.

``run`` (the cases and the experiment), ``jobs`` (one planner on one case, replayed and
scored), ``policies`` (one variant per training seed of a learned planner) and ``report``
(the per-planner summary and its Markdown table).
"""

from planner.experiments.heldout.jobs import fly_plan
from planner.experiments.heldout.policies import Variant, policy_variants
from planner.experiments.heldout.report import render_markdown, summarize_cases
from planner.experiments.heldout.run import (
    PAPER_SIZES,
    SCALES,
    Case,
    HeldoutScale,
    default_algos,
    file_cases,
    generated_cases,
    paper_cases,
    planner_version,
    run_heldout,
)

__all__ = [
    "PAPER_SIZES",
    "SCALES",
    "Case",
    "HeldoutScale",
    "Variant",
    "default_algos",
    "file_cases",
    "fly_plan",
    "generated_cases",
    "paper_cases",
    "planner_version",
    "policy_variants",
    "render_markdown",
    "run_heldout",
    "summarize_cases",
]
