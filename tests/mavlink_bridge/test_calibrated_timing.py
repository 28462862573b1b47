"""The copter completion-time model predicts the mission time the emulator flies with the
firmware's kinematics (acceleration, climb rate, stop at every waypoint) within 15 %, for both
personalities, over loopback; the paper's point mass does not."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from mavlink_bridge.link import GroundStation
from mavlink_bridge.mission import MavCmd, build_mission
from sim.config import Scenario
from sim.core import SwarmBatch
from sim.model import SystemModel

emulator = pytest.importorskip("sim.emulator")
EmulatorSwarm = emulator.EmulatorSwarm
from sim.emulator.firmware import calibrated_scenario  # noqa: E402
from sim.emulator.types import FlightMode  # noqa: E402

HOME = (47.397742, 8.545594)
# 14 cells of a boustrophedon from the SW corner: 13 legs of 88 m, two of them turns
CELLS = [(r, c if (4 - r) % 2 == 0 else 4 - c) for r in range(4, -1, -1) for c in range(5)][:14]


def _predicted_s(scenario: Scenario) -> float:
    """The model's completion time of CELLS: replayed through the core, as every planner does."""
    model = SystemModel.from_scenario(scenario)
    core = SwarmBatch(model)
    core.reset(n_active=1)
    cols = model.cols
    assert core.pos[0, 0] == CELLS[0][0] * cols + CELLS[0][1]
    for r, c in CELLS[1:]:
        a = int(np.flatnonzero(model.move_target[core.pos[0, 0]] == r * cols + c)[0])
        core.step(np.array([[a] + [0] * (core.U - 1)]))
        assert core.pos[0, 0] == r * cols + c, "the replay was blocked"
    return float(core.metrics()["completion_time_s"][0])


async def _flown_s(scenario: Scenario, firmware: str, origin) -> float:
    """Simulated seconds from lift-off to the end of the last waypoint's hold."""
    plan = {"grid": [5, 5], "uavs": [{"id": 0, "cells": [list(x) for x in CELLS]}]}
    items = build_mission(plan, 0, origin=origin, scenario=scenario, firmware=firmware)
    last_wp = max(it.seq for it in items if it.command == MavCmd.NAV_WAYPOINT)
    async with GroundStation("udpin://127.0.0.1:0") as gs:
        async with EmulatorSwarm(
            1,
            base_port=0,
            gcs_port=gs.local_address[1],
            home_lat_lon=HOME,
            speedup=20.0,
            scenario=scenario,
            firmware=firmware,
            kinematics="firmware",
            gcs_timeout_s=None,
        ) as swarm:
            await gs.wait_vehicles(sysids=[1], timeout_s=20)
            await gs.upload_mission(1, items)
            await gs.fly_mission(1, ready_timeout_s=30)
            t0 = None
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:
                s = swarm.vehicle_state(1)
                if t0 is None and s.armed and s.relative_altitude_m > 0.05:
                    t0 = s.sim_time_s
                if t0 is not None and (
                    s.current_seq > last_wp or s.mission_finished or s.mode is FlightMode.RTL
                ):
                    return s.sim_time_s - t0
                await asyncio.sleep(0.01)
    raise AssertionError("the mission did not reach its last waypoint in 90 s")


@pytest.mark.timeout(240)
@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_the_copter_model_predicts_the_flown_mission_time(firmware, origin) -> None:
    roomy = Scenario.model_validate({"mission": {"t_max_s": 600.0}})
    calibrated = calibrated_scenario(roomy, firmware)
    flown = asyncio.run(asyncio.wait_for(_flown_s(calibrated, firmware, origin), 150))
    predicted = _predicted_s(calibrated)
    assert predicted == pytest.approx(flown, rel=0.15), (predicted, flown)
    if firmware == "ardupilot":
        # the paper's point mass at the same speed misses by a third (no climb, no braking)
        paper = _predicted_s(
            roomy.model_copy(
                update={
                    "uav": calibrated.uav.model_copy(update={"kinematics": roomy.uav.kinematics})
                }
            )
        )
        assert paper < 0.85 * flown, (paper, flown)
