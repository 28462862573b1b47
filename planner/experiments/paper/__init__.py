"""``swarmplan experiment paper``: the paper's figures, the optimality gap to ``exact`` and
meta-RL's adaptation.

``run`` (the experiment: its jobs through :mod:`planner.experiments.jobs`), ``jobs`` (what one
worker computes for one learner and seed, or one fixed planner) and ``report`` (the results
summarised into ``results.json``, figures and Markdown tables).
"""

from planner.experiments.paper.jobs import ALGOS, LEARNERS, SCALES, fixed_job, learner_job
from planner.experiments.paper.report import assemble, figures, render_markdown
from planner.experiments.paper.run import run_paper

__all__ = [
    "ALGOS",
    "LEARNERS",
    "SCALES",
    "assemble",
    "figures",
    "fixed_job",
    "learner_job",
    "render_markdown",
    "run_paper",
]
