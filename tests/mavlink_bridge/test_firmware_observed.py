"""What PX4 v1.16 and ArduCopter 4.7 SITL did with the service's missions (docs/autopilots.md),
against the emulator's personalities that reproduce it, through the ground station:

- PX4 answers a MISSION_START sent right after the upload's MISSION_ACK with ``DENIED``
  ("Mission start denied! No valid mission") until it has checked the mission: the ground
  station retries within a bound and the vehicle flies;
- at the mission's own final RTL (PX4 in AUTO.RTL, ArduCopter in AUTO) neither firmware reports
  that item reached: the mission is finished when the vehicle turns home after its last
  waypoint, not when it has landed, and it is no "uncommanded RTL".
"""

from __future__ import annotations

import asyncio
import time

import pytest

from mavlink_bridge.errors import CommandDeniedError
from mavlink_bridge.events import EventKind
from mavlink_bridge.link import GroundStation
from mavlink_bridge.mission import build_mission

emulator = pytest.importorskip("sim.emulator")
EmulatorSwarm = emulator.EmulatorSwarm

HOME = (47.397742, 8.545594)


def _plan(cells: list[tuple[int, int]]) -> dict:
    return {"grid": [5, 5], "uavs": [{"id": 0, "cells": [list(x) for x in cells]}]}


def run(coro, timeout_s: float = 90.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def _swarm(gs: GroundStation, firmware: str, scenario, speedup: float = 40.0):
    return EmulatorSwarm(
        1,
        base_port=0,
        gcs_port=gs.local_address[1],
        home_lat_lon=HOME,
        speedup=speedup,
        scenario=scenario,
        firmware=firmware,
        gcs_timeout_s=None,
    )


def test_px4_mission_start_right_after_the_upload_waits_for_its_mission_check(scenario, origin):
    items = build_mission(
        _plan([(4, 0), (3, 0), (3, 1)]), 0, origin=origin, scenario=scenario, firmware="px4"
    )

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            # at speedup 1 PX4's check (PX4.mission_check_s, simulated) lasts 0.5 s of wall time
            async with _swarm(gs, "px4", scenario, speedup=1.0):
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                await gs.arm_when_ready(1, timeout_s=20)
                await gs.upload_mission(1, items)
                # a single MISSION_START at once is refused, as PX4 SITL refused it
                with pytest.raises(CommandDeniedError):
                    await gs.command_long(1, 300, (0.0, 0.0), retries=0)
                await gs.upload_mission(1, items)
                t0 = time.monotonic()
                await gs.fly_mission(1, ready_timeout_s=20)  # retried until PX4 has checked it
                waited = time.monotonic() - t0
                deadline = time.monotonic() + 10
                while (gs.vehicle_state(1).relative_altitude_m or 0.0) < 1.0:
                    assert time.monotonic() < deadline, "the vehicle never flew its mission"
                    await asyncio.sleep(0.05)
                return waited

    assert run(go()) < 5.0


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_the_missions_own_rtl_finishes_it_in_the_air_and_is_no_leave(firmware, scenario, origin):
    items = build_mission(
        _plan([(4, 0), (3, 0), (3, 1)]), 0, origin=origin, scenario=scenario, firmware=firmware
    )

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", scenario=scenario) as gs:
            events = []
            gs.on_event(events.append)
            async with _swarm(gs, firmware, scenario):
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                await gs.upload_mission(1, items)
                await gs.fly_mission(1, ready_timeout_s=20)
                deadline = time.monotonic() + 40
                while not any(e.kind is EventKind.MISSION_FINISHED for e in events):
                    assert time.monotonic() < deadline, [e.to_json() for e in events]
                    await asyncio.sleep(0.02)
                st = gs.vehicle_state(1)
                finished_armed = st.armed
                while gs.vehicle_state(1).armed:  # it lands at home and disarms
                    assert time.monotonic() < deadline + 40, "it never landed"
                    await asyncio.sleep(0.05)
                return finished_armed, events, set(st.reached_seqs)

    finished_armed, events, reached = run(go())
    assert finished_armed, "the mission finished only once the vehicle had landed"
    assert not [e for e in events if e.kind is EventKind.LEFT], [e.to_json() for e in events]
    assert len(items) - 1 not in reached  # no MISSION_ITEM_REACHED of the RTL item
