"""The planners and everything around them: one planner interface, training, experiments.

* ``base``, ``configs``, ``objective``, ``training``, ``train_result``, ``runs``: what every
  planner and trainer shares (the interface and registry, the configs, the one objective, the
  one training entry point, run folders), and ``cli`` (the ``swarmplan`` subcommands);
* :mod:`planner.pomo`: the POMO-trained policy searched at decision time;
* :mod:`planner.exact`: the exact planner (CP-SAT, bounds, the DP reference);
* :mod:`planner.baselines`: meta-RL, shared, the Stable-Baselines3 learners, greedy and
  lawnmower;
* :mod:`planner.experiments`: the job engine, statistics, and the paper's and the held-out
  experiments;
* ``policies/``: the shipped policy files.

:func:`get_planner`, :func:`planner_names` and the interface of :mod:`planner.base` are
re-exported here, loaded on first use so that ``import planner.configs`` (the CLI's help)
does not compile the model's kernels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from planner.base import (
        FramePlanner,
        Plan,
        Planner,
        SwarmState,
        UnknownPlannerError,
        get_planner,
        planner_names,
        register_planner,
    )

__all__ = [
    "FramePlanner",
    "Plan",
    "Planner",
    "SwarmState",
    "UnknownPlannerError",
    "get_planner",
    "planner_names",
    "register_planner",
]


def __getattr__(name: str) -> Any:
    if name in __all__:
        import planner.base

        return getattr(planner.base, name)
    raise AttributeError(f"module 'planner' has no attribute {name!r}")
