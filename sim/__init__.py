"""swarmplan.sim: the paper's system model, the swarm environments and the MAVLink UAV emulator.

Importing :mod:`sim` registers the Gymnasium id ``swarmplan/StrategicCoverage-v0``.
"""

from __future__ import annotations

import gymnasium as _gym

ENV_ID = "swarmplan/StrategicCoverage-v0"

if ENV_ID not in _gym.registry:
    _gym.register(id=ENV_ID, entry_point="sim.env:StrategicCoverageEnv")

__all__ = ["ENV_ID"]
