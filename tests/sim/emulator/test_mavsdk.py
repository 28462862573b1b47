"""MAVSDK 4 (the ctypes binding, no server) as the ground station of the emulator.

One ``Mavsdk`` ground-station instance on one UDP connection discovers every vehicle; then
MissionRaw upload and download, the telemetry position, battery and health streams, Action arm,
takeoff, return to launch, hold and land, and a MissionRaw mission flown to the end with its
progress, each call bounded by ``asyncio.wait_for``.
"""

from __future__ import annotations

import asyncio
import math
import socket

import pytest

from sim.emulator import EmulatorSwarm, FlightMode
from sim.emulator.testing import HOME, waypoints

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
pytestmark = pytest.mark.timeout(60)

N_VEHICLES = 4


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _systems(mavsdk, n: int, timeout_s: float) -> list:
    async def poll() -> list:
        while True:
            systems = await mavsdk.get_systems()
            if len(systems) >= n:
                return systems
            await asyncio.sleep(0.05)

    return await asyncio.wait_for(poll(), timeout_s)


async def _eventually(check, *, timeout_s: float, poll_s: float = 0.05) -> bool:
    """Await ``check()`` until it is true or ``timeout_s`` passes; the last answer."""
    deadline = asyncio.get_running_loop().time() + timeout_s
    while True:
        ok = await asyncio.wait_for(check(), timeout_s)
        if ok or asyncio.get_running_loop().time() >= deadline:
            return bool(ok)
        await asyncio.sleep(poll_s)


async def _first(agen, timeout_s: float = 5.0, cond=None):
    """The first item of a MAVSDK subscription (that satisfies ``cond``), within ``timeout_s``."""

    async def first():
        async for item in agen:
            if cond is None or cond(item):
                return item

    try:
        return await asyncio.wait_for(first(), timeout_s)
    finally:
        await agen.aclose()


async def _scenario(port: int, swarm: EmulatorSwarm) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await asyncio.wait_for(mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}"), 5)
        systems = await _systems(mavsdk, N_VEHICLES, timeout_s=10)
        by_id = {await s.get_system_id(): s for s in systems}
        assert sorted(by_id) == list(range(1, N_VEHICLES + 1))
        for s in systems:  # the autopilot component is discovered just after the system
            assert await _eventually(s.has_autopilot, timeout_s=5)

        system = by_id[3]
        mission = MissionRawAsync(system)
        items = [
            MissionItem(
                seq=i,
                frame=it["frame"],
                command=it["command"],
                current=it["current"],
                autocontinue=it["autocontinue"],
                param1=it["param1"],
                param2=it["param2"],
                param3=it["param3"],
                param4=it["param4"],
                x=it["x"],
                y=it["y"],
                z=it["z"],
                mission_type=0,
            )
            for i, it in enumerate(waypoints(8))
        ]
        await asyncio.wait_for(mission.upload_mission(items), 10)
        down = await asyncio.wait_for(mission.download_mission(), 10)
        assert [(d.seq, d.command, d.x, d.y, d.z) for d in down] == [
            (i.seq, i.command, i.x, i.y, i.z) for i in items
        ]
        assert len(swarm.vehicle_state(3).mission_items) == 8

        telemetry = TelemetryAsync(system)
        home = swarm.vehicle_state(3)
        pos = await _first(telemetry.subscribe_position())
        assert math.isclose(pos.latitude_deg, home.home_lat_deg, abs_tol=1e-6)
        assert math.isclose(pos.longitude_deg, home.home_lon_deg, abs_tol=1e-6)
        battery = await _first(telemetry.subscribe_battery())
        assert battery.remaining_percent == pytest.approx(100.0, abs=1.0)
        assert battery.voltage_v > 14

        action = ActionAsync(system)
        await asyncio.wait_for(action.arm(), 5)
        assert swarm.vehicle_state(3).armed
        await asyncio.wait_for(action.takeoff(), 5)
        assert await _first(telemetry.subscribe_in_air(), 10, cond=bool)
        await asyncio.sleep(0.3)
        snap = swarm.vehicle_state(3)
        assert snap.relative_altitude_m > 1 and not snap.landed
        await asyncio.wait_for(action.return_to_launch(), 5)
        assert swarm.vehicle_state(3).mode is FlightMode.RTL
        for _ in range(100):
            if swarm.vehicle_state(3).landed:
                break
            await asyncio.sleep(0.1)
        assert swarm.vehicle_state(3).landed

        # another vehicle on the same connection flies a whole MissionRaw mission
        system = by_id[1]
        mission, action, telemetry = (
            MissionRawAsync(system),
            ActionAsync(system),
            TelemetryAsync(system),
        )
        health = await _first(
            telemetry.subscribe_health(),
            10,
            cond=lambda h: h.is_global_position_ok and h.is_home_position_ok and h.is_armable,
        )
        assert health.is_gyrometer_calibration_ok
        await asyncio.wait_for(mission.upload_mission(items[:4]), 10)
        await asyncio.wait_for(action.arm(), 5)
        await asyncio.wait_for(mission.start_mission(), 5)
        progress = mission.subscribe_mission_progress()
        try:

            async def finished() -> None:
                async for p in progress:
                    if p.current == p.total == 4:
                        return

            await asyncio.wait_for(finished(), 15)
        finally:
            await progress.aclose()
        assert await _eventually(mission.is_mission_finished, timeout_s=5)
        assert swarm.vehicle_state(1).reached_seqs == (0, 1, 2, 3)
        await asyncio.wait_for(action.hold(), 5)
        assert swarm.vehicle_state(1).mode is FlightMode.HOLD
        await asyncio.wait_for(action.land(), 5)
        await asyncio.wait_for(mission.clear_mission(), 5)
        assert swarm.vehicle_state(1).mission_items == ()
        # the others never moved
        assert not any(swarm.vehicle_state(i).armed for i in (2, 4))


def test_mavsdk_ground_station_sees_whole_swarm() -> None:
    port = _free_udp_port()
    with EmulatorSwarm(
        N_VEHICLES, base_port=0, gcs_port=port, speedup=30.0, home_lat_lon=HOME
    ) as swarm:
        asyncio.run(asyncio.wait_for(_scenario(port, swarm), 45))
