"""The bridge against the built-in emulator (``sim.emulator``), through the lossy proxy.

Loopback only, ephemeral ports, every wait bounded.
"""

from __future__ import annotations

import asyncio
import json
import time
from dataclasses import replace

import pytest

from mavlink_bridge.errors import MissionTimeoutError, MissionUnsupportedError
from mavlink_bridge.events import EventKind, LeaveReason
from mavlink_bridge.link import GroundStation
from mavlink_bridge.mission import build_mission, build_missions, missions_equal
from mavlink_bridge.modes import FlightMode

emulator = pytest.importorskip("sim.emulator")
EmulatorSwarm = emulator.EmulatorSwarm
Fault = emulator.Fault

HOME = (47.397742, 8.545594)

# a boustrophedon over the 5 x 5 grid from the SW corner: 24 cells -> takeoff + 23 waypoints + RTL
_SNAKE = [(r, c if (4 - r) % 2 == 0 else 4 - c) for r in range(4, -1, -1) for c in range(5)]


def _plan(n: int) -> dict:
    return {
        "grid": [5, 5],
        "uavs": [{"id": u, "cells": [list(x) for x in _SNAKE[u : u + 24]]} for u in range(n)],
    }


def run(coro, timeout_s: float = 60.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


def test_7_vehicles_25_items_each_at_20pct_loss(lossy_proxy, scenario, origin):
    plan = _plan(2)
    missions = {
        s: build_mission(plan, (s - 1) % 2, origin=origin, scenario=scenario) for s in range(1, 8)
    }
    assert all(len(m) == 25 for m in missions.values())

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            proxy = lossy_proxy(gs.local_address[1], loss=0.2, duplicate=0.05, reorder=0.05, seed=7)
            async with EmulatorSwarm(
                7,
                base_port=0,
                gcs_port=proxy.port,
                home_lat_lon=HOME,
                speedup=50.0,
                scenario=scenario,
            ) as swarm:
                await gs.wait_vehicles(7, timeout_s=10)
                t0 = time.monotonic()
                await asyncio.gather(*[gs.upload_mission(s, missions[s]) for s in range(1, 8)])
                upload_s = time.monotonic() - t0
                backs = await asyncio.gather(*[gs.download_mission(s) for s in range(1, 8)])
                for s in range(1, 8):
                    assert missions_equal(missions[s], backs[s - 1]), f"vehicle {s}"
                    stored = swarm.vehicle_state(s).mission_items
                    assert [(i.seq, i.command, i.x, i.y) for i in stored] == [
                        (i.seq, i.command, i.x, i.y) for i in missions[s]
                    ]
                assert proxy.counts["dropped"] > 50 and proxy.counts["duplicated"] > 0
                return upload_s

    upload_s = run(go())
    assert upload_s < 30.0


def test_dead_link_gives_a_typed_timeout_within_the_spec_bound(lossy_proxy, scenario, origin):
    items = build_mission(_plan(1), 0, origin=origin, scenario=scenario)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            proxy = lossy_proxy(gs.local_address[1])
            async with EmulatorSwarm(
                1, base_port=0, gcs_port=proxy.port, home_lat_lon=HOME, speedup=50.0
            ):
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                proxy.set(loss=1.0)
                t0 = time.monotonic()
                with pytest.raises(MissionTimeoutError) as info:
                    await gs.upload_mission(1, items)
                elapsed = time.monotonic() - t0
                bound = gs.timeouts.dead_link_bound_s
                assert bound == pytest.approx(9.0)
                assert bound - 0.5 <= elapsed <= bound + 0.5
                assert info.value.sysid == 1 and info.value.item is None and info.value.retries == 5
                assert gs._vehicles[1].mission_inbox is None  # nothing left waiting

    run(go())


def test_stopped_heartbeats_give_left_within_3_s_and_a_new_vehicle_joins(scenario):
    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            events = []
            gs.on_event(events.append)
            async with EmulatorSwarm(
                2, base_port=0, gcs_port=gs.local_address[1], home_lat_lon=HOME, speedup=50.0
            ) as swarm:
                await gs.wait_vehicles(2, timeout_s=10)
                await asyncio.sleep(0.3)
                swarm.kill(2)
                t0 = time.monotonic()
                while not any(e.kind is EventKind.LEFT and e.sysid == 2 for e in events):
                    assert time.monotonic() - t0 < 3.0, "no 'left' event within 3 s"
                    await asyncio.sleep(0.02)
                left = [e for e in events if e.kind is EventKind.LEFT][0]
                assert left.reason is LeaveReason.HEARTBEAT_LOST
                assert gs.snapshot().active == [1]
                new = swarm.add_vehicle()
                await gs.wait_vehicles(sysids=[new], timeout_s=5)
                assert any(e.kind is EventKind.JOINED and e.sysid == new for e in events)

    run(go())


def test_error_ack_keeps_the_old_mission_and_the_next_upload_works(scenario, origin):
    good = build_mission(_plan(1), 0, origin=origin, scenario=scenario)
    bad = list(good)
    bad[2] = replace(bad[2], command=31000)  # a command the emulator does not support

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            async with EmulatorSwarm(
                1, base_port=0, gcs_port=gs.local_address[1], home_lat_lon=HOME, speedup=50.0
            ):
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                await gs.upload_mission(1, good)
                with pytest.raises(MissionUnsupportedError) as info:
                    await gs.upload_mission(1, bad)
                assert (info.value.sysid, info.value.item, int(info.value.result)) == (1, 2, 3)
                assert missions_equal(good, await gs.download_mission(1))  # old mission kept
                shorter = good[:5] + [replace(good[-1], seq=5)]
                await gs.upload_mission(1, shorter)
                assert missions_equal(shorter, await gs.download_mission(1))

    run(go())


def test_legacy_requests_ardupilot_style(scenario, origin):
    items = build_mission(_plan(1), 0, origin=origin, scenario=scenario)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            async with EmulatorSwarm(
                1,
                base_port=0,
                gcs_port=gs.local_address[1],
                home_lat_lon=HOME,
                speedup=50.0,
                vehicle_options={"legacy_mission_requests": True},
            ):
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                await gs.upload_mission(1, items)
                assert missions_equal(items, await gs.download_mission(1))

    run(go())


def test_fly_two_missions_to_the_end(scenario, origin):
    plan = {
        "grid": [5, 5],
        "uavs": [
            {"id": 0, "cells": [[4, 0], [3, 0], [2, 0], [2, 1]]},
            {"id": 1, "cells": [[4, 1], [3, 1], [2, 1], [1, 1], [1, 2], [1, 3]]},
        ],
    }
    missions = build_missions(plan, origin=origin, scenario=scenario)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", scenario=scenario, origin=origin) as gs:
            async with EmulatorSwarm(
                2,
                base_port=0,
                gcs_port=gs.local_address[1],
                home_lat_lon=(origin.lat_deg, origin.lon_deg),
                speedup=100.0,
                scenario=scenario,
            ):
                await gs.wait_vehicles(2, timeout_s=10)
                await asyncio.sleep(0.3)
                assert gs.vehicle_state(1).cell == (4, 0) and gs.vehicle_state(2).cell == (4, 1)
                finished = asyncio.Event()
                done = set()

                def on(ev):
                    if ev.kind is EventKind.MISSION_FINISHED:
                        done.add(ev.sysid)
                        if done == {1, 2}:
                            finished.set()

                gs.on_event(on)
                for s in (1, 2):
                    await gs.upload_mission(s, missions[s - 1])
                    await gs.fly_mission(s)
                await asyncio.wait_for(finished.wait(), 40)
                snap = gs.snapshot()
                assert snap.vehicles[1].cells_visited == ((3, 0), (2, 0), (2, 1))
                assert snap.vehicles[2].cells_visited == ((3, 1), (2, 1), (1, 1), (1, 2), (1, 3))
                assert snap.visits[(2, 1)] == 2
                assert (
                    snap.demand_served[(2, 0)] == 1 and snap.remaining_demand[(1, 3)] == 2
                )  # demands 2 and 3
                ps = snap.planner_state()
                assert ps["visited"] >= {(2, 1), (1, 3)} and set(ps["cells"]) <= {0, 1}
                json.dumps(snap.to_json())
                # no uncommanded-RTL "left" for the mission's own RTL
                assert not [e for e in gs.event_history if e.kind is EventKind.LEFT]

    run(go(), 80)


def test_low_battery_failure_makes_the_vehicle_leave_and_rejoin(scenario, origin):
    items = build_mission(_plan(1), 0, origin=origin, scenario=scenario)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", scenario=scenario) as gs:
            events = []
            gs.on_event(events.append)
            async with EmulatorSwarm(
                1, base_port=0, gcs_port=gs.local_address[1], home_lat_lon=HOME, speedup=50.0
            ) as swarm:
                await gs.wait_vehicles(1, timeout_s=10)
                await gs.upload_mission(1, items)
                await gs.fly_mission(1)
                await asyncio.to_thread(
                    swarm.wait_until, 1, lambda s: s.relative_altitude_m > 20, timeout_s=10
                )
                swarm.inject(1, Fault.battery_failure(0.1))
                t0 = time.monotonic()
                # bounds for a loaded 2-core machine (alone it leaves in ~0.1 s; 5 s missed by 7 ms
                # while four other test runs shared the machine)
                while not any(e.kind is EventKind.LEFT for e in events):
                    assert time.monotonic() - t0 < 20.0
                    await asyncio.sleep(0.02)
                assert [e.reason for e in events if e.kind is EventKind.LEFT][
                    0
                ] is LeaveReason.LOW_BATTERY
                # it lands, recharges (60 s simulated = 1.2 s here) and comes back
                while not any(e.kind is EventKind.REJOINED for e in events):
                    assert time.monotonic() - t0 < 40.0, [e.to_json() for e in events]
                    await asyncio.sleep(0.05)
                assert gs.vehicle_state(1).in_swarm and gs.vehicle_state(1).battery_fraction > 0.5
                rejoined = [e for e in events if e.kind is EventKind.REJOINED][0]
                assert rejoined.reason is LeaveReason.LOW_BATTERY
                assert [e.kind for e in events].count(
                    EventKind.LEFT
                ) == 1  # its RTL was no new leave

    run(go())


def test_signed_link_with_the_emulator(scenario, origin):
    from mavlink_bridge.signing import SigningConfig

    key = bytes(range(100, 132))
    items = build_mission(_plan(1), 0, origin=origin, scenario=scenario)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", signing=SigningConfig(key=key)) as gs:
            async with EmulatorSwarm(
                1,
                base_port=0,
                gcs_port=gs.local_address[1],
                home_lat_lon=HOME,
                speedup=50.0,
                signing_key=key,
            ) as swarm:
                await gs.wait_vehicles(1, timeout_s=10)
                await gs.upload_mission(1, items)
                assert missions_equal(items, await gs.download_mission(1))
                assert swarm.vehicle_state(1).counters.forged == 0 and gs.stats.forged_dropped == 0

    run(go())


def test_mavsdk_reads_what_we_uploaded_and_wrote(scenario, origin):
    """Interoperability: MAVSDK's MissionRaw downloads our upload, and imports our .plan."""
    from mavlink_bridge.formats import to_qgc_plan
    from mavlink_bridge.interop import (
        mavsdk_download_mission,
        mavsdk_import_qgc_plan,
        mavsdk_list_systems,
    )

    items = build_mission(_plan(1), 0, origin=origin, scenario=scenario)
    frame = {3: 6, 0: 5}

    async def go():
        async with EmulatorSwarm(
            1, base_port=0, gcs_port=None, home_lat_lon=HOME, speedup=50.0
        ) as swarm:
            url = f"udpout://127.0.0.1:{swarm.ports[1]}"
            async with GroundStation(url) as gs:
                await gs.wait_vehicles(sysids=[1], timeout_s=10)
                await gs.upload_mission(1, items)
            assert missions_equal(items, await mavsdk_download_mission(url, 1, timeout_s=10))
            doc = json.dumps(to_qgc_plan(items, firmware="px4"))
            imported = await mavsdk_import_qgc_plan(url, 1, doc, timeout_s=10)
            imported = [
                replace(i, frame=frame.get(i.frame, i.frame)) for i in imported
            ]  # MAVSDK keeps 3 for 6
            assert missions_equal(items, imported)
            systems = await mavsdk_list_systems(url, listen_s=1.0)
            assert [(s["sysid"], s["firmware"]) for s in systems] == [(1, "px4")]

    run(go())


def test_gcs_link_loss_failsafe_and_reconcile(scenario, origin):
    """A 3.5 s link cut far from home: the station marks the vehicle lost; the vehicle's GCS-loss
    failsafe (1.6 s) sends it home; back on the link it stays out of the swarm until it has landed."""
    items = build_mission(_plan(1), 0, origin=origin, scenario=scenario)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", scenario=scenario) as gs:
            events = []
            gs.on_event(events.append)
            async with EmulatorSwarm(
                1,
                base_port=0,
                gcs_port=gs.local_address[1],
                home_lat_lon=HOME,
                speedup=10.0,
                gcs_timeout_s=1.6,
                scenario=scenario,
            ) as swarm:
                await gs.wait_vehicles(1, timeout_s=10)
                await gs.upload_mission(1, items)
                await gs.fly_mission(1)
                await asyncio.to_thread(
                    swarm.wait_until, 1, lambda s: s.current_seq >= 6, timeout_s=15
                )
                t0 = time.monotonic()
                swarm.inject(1, Fault.link_cut(3.5))
                while not any(e.kind is EventKind.LEFT for e in events):
                    assert time.monotonic() - t0 < 3.0
                    await asyncio.sleep(0.02)
                while time.monotonic() - t0 < 3.5 or gs.vehicle_state(1).link.heartbeat_age_s > 0.3:
                    assert time.monotonic() - t0 < 8.0
                    await asyncio.sleep(0.05)
                st = gs.vehicle_state(1)
                assert st.armed and st.mode is FlightMode.RTL  # flying home on its own
                assert not st.in_swarm and st.left_reason == "uncommanded_rtl"
                assert [e.kind for e in events].count(EventKind.REJOINED) == 0
                while not any(e.kind is EventKind.REJOINED for e in events):  # landed at home
                    assert time.monotonic() - t0 < 30.0
                    await asyncio.sleep(0.05)
                assert not gs.vehicle_state(1).armed and gs.vehicle_state(1).in_swarm
                left = [e for e in events if e.kind is EventKind.LEFT]
                assert len(left) == 1 and left[0].reason is LeaveReason.HEARTBEAT_LOST

    run(go(), 60)


def test_corrupted_datagrams_are_counted_and_uploads_still_succeed(scenario, origin):
    items = build_mission(_plan(1), 0, origin=origin, scenario=scenario)
    if not hasattr(Fault, "corruption"):
        pytest.skip("this emulator has no corruption fault")

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            async with EmulatorSwarm(
                1, base_port=0, gcs_port=gs.local_address[1], home_lat_lon=HOME, speedup=50.0
            ) as swarm:
                await gs.wait_vehicles(1, timeout_s=10)
                swarm.inject(1, Fault.corruption(30))
                await gs.upload_mission(1, items)
                assert missions_equal(items, await gs.download_mission(1))
                assert gs.stats.bad_packets > 0

    run(go())
