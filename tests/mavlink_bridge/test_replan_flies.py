"""Replans that fly and readiness before arming, against both emulator personalities over
loopback: after a re-upload to an airborne vehicle the new mission is flown from its first item
(ArduCopter would otherwise go on from its old item number), and arming waits for the vehicle
to report a position estimate, retrying refused arms within a bound."""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace

import pytest

from mavlink_bridge.errors import CommandDeniedError, MissionSetCurrentError, NotReadyError
from mavlink_bridge.link import GroundStation
from mavlink_bridge.mission import MavCmd, build_mission, first_flight_seq

emulator = pytest.importorskip("sim.emulator")
EmulatorSwarm = emulator.EmulatorSwarm

HOME = (47.397742, 8.545594)
FIRMWARES = ["px4", "ardupilot"]
# a boustrophedon over the 5 x 5 grid from the SW corner
_SNAKE = [(r, c if (4 - r) % 2 == 0 else 4 - c) for r in range(4, -1, -1) for c in range(5)]


def _plan(cells: list[tuple[int, int]]) -> dict:
    return {"grid": [5, 5], "uavs": [{"id": 0, "cells": [list(x) for x in cells]}]}


def _airborne(items):
    """The replan of a vehicle in the air: no takeoff (what the service uploads)."""
    kept = [it for it in items if it.command != MavCmd.NAV_TAKEOFF]
    return [replace(it, seq=j, current=int(j == 0)) for j, it in enumerate(kept)]


def run(coro, timeout_s: float = 90.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def _until(pred, *, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.05)


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_a_replan_uploaded_in_flight_is_flown_from_its_first_item(firmware, scenario, origin):
    first_mission = build_mission(
        _plan(_SNAKE[:12]), 0, origin=origin, scenario=scenario, firmware=firmware
    )
    # the replan: 12 other cells, more items than the index the vehicle has reached
    replan = _airborne(
        build_mission(_plan(_SNAKE[12:24]), 0, origin=origin, scenario=scenario, firmware=firmware)
    )
    k = first_flight_seq(firmware)
    waypoints = [it.seq for it in replan if it.command == MavCmd.NAV_WAYPOINT and it.seq >= k]
    assert len(waypoints) == 11  # the first cell is where the takeoff climbs

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            async with EmulatorSwarm(
                1,
                base_port=0,
                gcs_port=gs.local_address[1],
                home_lat_lon=HOME,
                speedup=40.0,
                scenario=scenario,
                firmware=firmware,
                gcs_timeout_s=None,
            ):
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                await gs.upload_mission(1, first_mission)
                await gs.fly_mission(1, ready_timeout_s=20)
                await _until(
                    lambda: (gs.vehicle_state(1).mission_current_seq or 0) >= 6,
                    timeout_s=40,
                    what="item 6 of the first mission",
                )
                await gs.upload_replan(1, replan)
                await gs.fly_replanned(1)
                st = await _until(
                    lambda: (s := gs.vehicle_state(1)).mission_finished and s,
                    timeout_s=40,
                    what="the replan to finish",
                )
                return st

    st = run(go())
    assert set(waypoints) <= set(st.reached_seqs), (waypoints, st.reached_seqs)


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_set_current_outside_the_mission_is_a_typed_error(firmware, scenario, origin):
    items = build_mission(_plan(_SNAKE[:3]), 0, origin=origin, scenario=scenario, firmware=firmware)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            async with EmulatorSwarm(
                1,
                base_port=0,
                gcs_port=gs.local_address[1],
                home_lat_lon=HOME,
                speedup=20.0,
                scenario=scenario,
                firmware=firmware,
                gcs_timeout_s=None,
            ):
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                await gs.upload_mission(1, items)
                with pytest.raises(MissionSetCurrentError) as info:
                    await gs.set_current(1, len(items) + 3)
                assert info.value.sysid == 1 and info.value.seq == len(items) + 3
                await gs.set_current(1, 1)  # inside the mission: confirmed by MISSION_CURRENT

    run(go())


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_arming_waits_for_the_vehicle_to_be_ready(firmware, scenario):
    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            # 20 simulated seconds at speedup 10: about 2 s of wall time
            async with EmulatorSwarm(
                1,
                base_port=0,
                gcs_port=gs.local_address[1],
                home_lat_lon=HOME,
                speedup=10.0,
                scenario=scenario,
                firmware=firmware,
                gcs_timeout_s=None,
                estimator_ready_s=20.0,
            ):
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                await asyncio.sleep(0.5)  # telemetry has come
                st = gs.vehicle_state(1)
                assert not st.ready and st.not_ready_reason and not st.position_estimated
                with pytest.raises(CommandDeniedError):
                    await gs.arm(1)  # what the service did before: the vehicle refuses
                t0 = time.monotonic()
                await gs.arm_when_ready(1, timeout_s=20)
                waited = time.monotonic() - t0
                st = gs.vehicle_state(1)
                assert st.ready and st.not_ready_reason is None and st.position_estimated
                await _until(lambda: gs.vehicle_state(1).armed, timeout_s=3, what="armed")
                return waited

    waited = run(go())
    assert waited > 0.3


def test_a_vehicle_never_ready_is_a_typed_error_within_its_bound(scenario):
    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            async with EmulatorSwarm(
                1,
                base_port=0,
                gcs_port=gs.local_address[1],
                home_lat_lon=HOME,
                speedup=1.0,
                scenario=scenario,
                firmware="ardupilot",
                gcs_timeout_s=None,
                estimator_ready_s=1e6,
            ):
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                t0 = time.monotonic()
                with pytest.raises(NotReadyError) as info:
                    await gs.arm_when_ready(1, timeout_s=1.5)
                return time.monotonic() - t0, info.value

    elapsed, err = run(go())
    assert 1.4 <= elapsed <= 4.0 and err.sysid == 1 and err.reason
