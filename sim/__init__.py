"""swarmplan.sim: the paper's system model, the swarm environments and the MAVLink UAV emulator.

Importing :mod:`sim` registers the Gymnasium id ``swarmplan/StrategicCoverage-v0``: the env of
:mod:`sim.env` with ``random_layout=True`` (the seed draws the device placement and the launch
cells) and ``max_episode_steps`` = the most steps of one frame of the paper's scenario (M = 24
slots x 8 UAV slots; pass ``max_episode_steps=`` to ``gymnasium.make`` for a larger scenario).
"""

from __future__ import annotations

import gymnasium as _gym

ENV_ID = "swarmplan/StrategicCoverage-v0"

#: most steps of one frame of the paper's scenario: ``mission.slots * uav.max_count`` (24 x 8)
PAPER_MAX_EPISODE_STEPS = 24 * 8

if ENV_ID not in _gym.registry:
    _gym.register(
        id=ENV_ID,
        entry_point="sim.env:StrategicCoverageEnv",
        max_episode_steps=PAPER_MAX_EPISODE_STEPS,
        kwargs={"random_layout": True},
    )

__all__ = ["ENV_ID", "PAPER_MAX_EPISODE_STEPS"]
