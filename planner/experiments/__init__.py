"""The experiments and what they share.

``jobs`` (a job, its on-disk cache, the local and Ray engines, code versions), ``stats``
(rliable-style IQM and bootstrap intervals over seeds), ``evaluate`` (a planner on the
objective), and one sub-package per experiment: :mod:`planner.experiments.paper`
(``swarmplan experiment paper``) and :mod:`planner.experiments.heldout`
(``swarmplan experiment heldout``).
"""

from planner.experiments.evaluate import evaluate_planner
from planner.experiments.jobs import (
    Job,
    JobCache,
    JobStallError,
    RayUnavailableError,
    code_version,
    content_key,
    parse_ray_address,
    run_jobs,
)
from planner.experiments.stats import (
    bootstrap_ci,
    improvement_scores,
    iqm,
    probability_of_improvement,
    summarize,
)

__all__ = [
    "Job",
    "JobCache",
    "JobStallError",
    "RayUnavailableError",
    "bootstrap_ci",
    "code_version",
    "content_key",
    "evaluate_planner",
    "improvement_scores",
    "iqm",
    "parse_ray_address",
    "probability_of_improvement",
    "run_jobs",
    "summarize",
]
