"""``pomo``: a fully convolutional policy trained POMO-style and searched at decision time.

``planner`` (the planner: the search, its bounds and budgets, the policy file), ``net`` (the
network, its features and rollouts), ``kernels`` (the compiled numba kernels), ``fused`` (the
search's compiled forward pass), ``train`` (shared-baseline REINFORCE) and ``eval`` (replans
and held-out targets, ``python -m planner.pomo.eval``; not imported here so that it runs as a
script).
"""

from planner.pomo.fused import FusedForward
from planner.pomo.net import CellTables, PomoNet
from planner.pomo.planner import (
    PlanSizeError,
    PomoPlanner,
    demand_bias,
    load_pomo,
    save_pomo,
    search,
)
from planner.pomo.train import train_pomo

__all__ = [
    "CellTables",
    "FusedForward",
    "PlanSizeError",
    "PomoNet",
    "PomoPlanner",
    "demand_bias",
    "load_pomo",
    "save_pomo",
    "search",
    "train_pomo",
]
