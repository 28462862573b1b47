"""GroundStation against a small fake vehicle over loopback UDP: conventions, typed errors,
commands, events, signing, and the heartbeat the station sends."""

from __future__ import annotations

import asyncio
import time

import pytest
from fake_vehicle import FakeConfig, start_fake

from mavlink_bridge.errors import (
    CommandDeniedError,
    CommandTimeoutError,
    MissionInvalidParamError,
    MissionResult,
    MissionResultError,
    MissionValidationError,
    VehicleNotFoundError,
    mission_result_error,
)
from mavlink_bridge.events import EventKind, LeaveReason
from mavlink_bridge.link import GroundStation, TransferTimeouts
from mavlink_bridge.mission import build_mission, missions_equal
from mavlink_bridge.modes import FlightMode, px4_custom_mode
from mavlink_bridge.signing import SigningConfig

PLAN = {
    "grid": [5, 5],
    "uavs": [{"id": 0, "cells": [[4, 0], [3, 0], [2, 0], [2, 1], [1, 1], [1, 2]]}],
}


def run(coro, timeout_s: float = 30.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def _until(pred, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.02)


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_upload_download_in_each_firmwares_convention(firmware, scenario, origin):
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario, firmware=firmware)
    ardupilot = firmware == "ardupilot"

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", scenario=scenario, origin=origin) as gs:
            fv = await start_fake(FakeConfig(sysid=3, ardupilot=ardupilot), gs.local_address[1])
            try:
                await gs.wait_vehicles(sysids=[3], timeout_s=5)
                assert gs.vehicle_state(3).firmware.value == firmware
                await gs.upload_mission(3, items)
                # ArduPilot asks with the legacy MISSION_REQUEST; PX4 with MISSION_REQUEST_INT
                assert fv.mission[0].seq == 0 and fv.mission[0].command == (16 if ardupilot else 22)
                back = await gs.download_mission(3)
                # ArduPilot gives NaN params back as 0.0 and current = 0
                assert missions_equal(items, back, nan_as_zero=ardupilot)
                if ardupilot:
                    assert "REQUEST_DATA_STREAM" in fv.cfg.received  # streams asked for on join
                await gs.clear_mission(3)
                assert fv.mission == [] and await gs.download_mission(3) == []
            finally:
                await fv.stop()

    run(go())


@pytest.mark.parametrize("code", [c for c in MissionResult if c != 0])
def test_each_error_ack_is_its_typed_error_and_the_next_upload_works(code, scenario, origin):
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            fv = await start_fake(FakeConfig(sysid=2, error_at=(3, int(code))), gs.local_address[1])
            try:
                await gs.wait_vehicles(sysids=[2], timeout_s=5)
                with pytest.raises(MissionResultError) as info:
                    await gs.upload_mission(2, items)
                err = info.value
                assert type(err) is type(
                    mission_result_error(sysid=2, item=3, result=int(code), operation="upload")
                )
                assert (err.sysid, err.item, err.result, err.operation) == (2, 3, code, "upload")
                assert "vehicle 2" in str(err) and "item 3" in str(err) and code.name in str(err)
                if 6 <= code <= 12:
                    assert isinstance(err, MissionInvalidParamError) and err.param_index == code - 5
                await gs.upload_mission(2, items)  # the vehicle answers normally now
                assert len(fv.mission) == len(items)
            finally:
                await fv.stop()

    run(go())


def test_invalid_missions_are_never_sent(scenario, origin):
    from mavlink_bridge.mission import MissionItem

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            fv = await start_fake(FakeConfig(sysid=1), gs.local_address[1])
            try:
                await gs.wait_vehicles(sysids=[1], timeout_s=5)
                bad = [MissionItem(seq=0, command=16, frame=6, x=950_000_000, z=10.0, current=1)]
                with pytest.raises(MissionValidationError, match="latitude"):
                    await gs.upload_mission(1, bad)
                await asyncio.sleep(0.1)
                assert "MISSION_COUNT" not in fv.cfg.received
                ap = build_mission(PLAN, 0, origin=origin, scenario=scenario, firmware="ardupilot")
                with pytest.raises(MissionValidationError, match="PX4 flies seq 0"):
                    await gs.upload_mission(1, ap)  # vehicle 1 is a PX4
                await asyncio.sleep(0.1)
                assert "MISSION_COUNT" not in fv.cfg.received
                with pytest.raises(VehicleNotFoundError, match="vehicle 9"):
                    await gs.upload_mission(9, bad)
            finally:
                await fv.stop()

    run(go())


def test_commands_ack_deny_and_timeout():
    async def go():
        async with GroundStation(
            "udpin://127.0.0.1:0", timeouts=TransferTimeouts(command_s=0.2, command_retries=2)
        ) as gs:
            fv = await start_fake(FakeConfig(sysid=4), gs.local_address[1])
            try:
                await gs.wait_vehicles(sysids=[4], timeout_s=5)
                await gs.arm(4)
                await gs.set_mode(4, FlightMode.MISSION)
                await gs.start_mission(4)
                await gs.return_to_launch(4)
                await gs.land(4)
                await gs.takeoff(4, 30.0)
                cmds = [c for c, _ in fv.commands]
                assert cmds == [400, 176, 300, 20, 21, 22]
                assert fv.commands[1][1] == (1.0, 4.0, 4.0)  # PX4 AUTO.MISSION = main 4, sub 4
                fv.cfg.command_result = 4  # FAILED
                with pytest.raises(CommandDeniedError) as info:
                    await gs.arm(4)
                assert (info.value.sysid, info.value.command, info.value.result) == (4, 400, 4)
                await fv.stop()  # silent now
                t0 = time.monotonic()
                with pytest.raises(CommandTimeoutError) as info:
                    await gs.arm(4)
                assert info.value.command == 400 and time.monotonic() - t0 < 0.2 * 3 + 0.3
            finally:
                await fv.stop()

    run(go())


def test_events_join_low_battery_uncommanded_rtl_and_rejoin():
    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            seen = []
            gs.on_event(seen.append)
            stream = gs.events()
            fv = await start_fake(
                FakeConfig(sysid=5, telemetry_hz=10.0, armed=True), gs.local_address[1]
            )
            try:
                first = await asyncio.wait_for(stream.__anext__(), 5)
                assert first.kind is EventKind.JOINED and first.sysid == 5
                fv.cfg.battery_pct = 10
                await _until(lambda: any(e.kind is EventKind.LEFT for e in seen))
                assert seen[-1].reason is LeaveReason.LOW_BATTERY
                assert not gs.vehicle_state(5).in_swarm
                fv.cfg.battery_pct = 95  # landed (disarmed) and recharged
                fv.cfg.armed = False
                await _until(lambda: seen[-1].kind is EventKind.REJOINED)
                fv.cfg.armed = True
                fv.cfg.custom_mode = px4_custom_mode(FlightMode.RTL)  # RTL nobody asked for
                await _until(lambda: seen[-1].kind is EventKind.LEFT)
                assert seen[-1].reason is LeaveReason.UNCOMMANDED_RTL
                fv.cfg.custom_mode = px4_custom_mode(FlightMode.HOLD)
                await _until(lambda: seen[-1].kind is EventKind.REJOINED)
                # an RTL we asked for is not a leave
                await gs.set_mode(5, FlightMode.RTL)
                await asyncio.sleep(1.3)
                assert (
                    gs.vehicle_state(5).mode is FlightMode.RTL
                    and seen[-1].kind is EventKind.REJOINED
                )
                fv.cfg.heartbeats = False
                t0 = time.monotonic()
                await _until(lambda: seen[-1].kind is EventKind.LEFT, 3.0)
                assert seen[-1].reason is LeaveReason.HEARTBEAT_LOST and time.monotonic() - t0 < 3.0
                fv.cfg.heartbeats = True
                await _until(lambda: seen[-1].kind is EventKind.REJOINED, 3.0)
                kinds = [
                    (e.kind.value, e.reason.value if e.reason else None) for e in gs.event_history
                ]
                assert kinds[0] == ("joined", None)
            finally:
                await fv.stop()

    run(go())


def test_the_station_heartbeats_as_255_190_at_1_hz():
    from pymavlink.dialects.v20 import common as M

    async def go():
        got = []

        class Sink(asyncio.DatagramProtocol):
            def __init__(self):
                self.p = M.MAVLink(None)

            def datagram_received(self, data, addr):
                for m in self.p.parse_buffer(data) or []:
                    got.append((time.monotonic(), m))

        loop = asyncio.get_running_loop()
        t, _ = await loop.create_datagram_endpoint(Sink, local_addr=("127.0.0.1", 0))
        port = t.get_extra_info("sockname")[1]
        try:
            async with GroundStation(f"udpout://127.0.0.1:{port}"):
                await asyncio.sleep(2.2)
        finally:
            t.close()
        hbs = [(ts, m) for ts, m in got if m.get_type() == "HEARTBEAT"]
        assert len(hbs) in (2, 3, 4)
        m = hbs[0][1]
        assert (m.get_srcSystem(), m.get_srcComponent(), m.type, m.autopilot) == (255, 190, 6, 8)
        assert hbs[1][0] - hbs[0][0] == pytest.approx(1.0, abs=0.15)

    run(go())


def test_signing_accepts_signed_and_drops_unsigned_forged_and_replayed(tmp_path):
    key = bytes(range(32))
    ts_file = tmp_path / "signing.ts"

    async def go():
        cfg = SigningConfig(key=key, timestamp_path=ts_file)
        async with GroundStation("udpin://127.0.0.1:0", signing=cfg) as gs:
            port = gs.local_address[1]
            signed = await start_fake(FakeConfig(sysid=6, signing_key=key), port)
            plain = await start_fake(FakeConfig(sysid=7), port)
            forged = await start_fake(FakeConfig(sysid=8, signing_key=bytes(32)), port)
            try:
                await gs.wait_vehicles(sysids=[6], timeout_s=5)
                await gs.arm(6)  # our signed COMMAND_LONG was accepted by the signed vehicle
                assert 400 in [c for c, _ in signed.commands]
                await asyncio.sleep(0.5)
                assert gs.vehicles() == [6]
                assert gs.stats.unsigned_dropped > 0 and gs.stats.forged_dropped > 0
                # replay one of vehicle 6's signed datagrams: dropped as replayed
                hb = signed.mav.heartbeat_encode(2, 12, 1, 0, 3).pack(signed.mav)
                signed.transport.sendto(bytes(hb), ("127.0.0.1", port))
                await asyncio.sleep(0.1)
                before = gs.stats.replayed_dropped
                signed.transport.sendto(bytes(hb), ("127.0.0.1", port))
                await asyncio.sleep(0.1)
                assert gs.stats.replayed_dropped == before + 1
                sent_ts = gs._mav.signing.timestamp
            finally:
                for f in (signed, plain, forged):
                    await f.stop()
            return sent_ts

    sent_ts = run(go())
    assert int(ts_file.read_text()) >= sent_ts  # persisted on close
    assert SigningConfig(key=key, timestamp_path=ts_file).initial_timestamp() > sent_ts
    assert "00010203" not in repr(SigningConfig(key=key))  # the key never shows


def test_garbage_and_bad_crc_are_counted_and_the_link_keeps_working(scenario, origin):
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            port = gs.local_address[1]
            fv = await start_fake(FakeConfig(sysid=1), port)
            try:
                await gs.wait_vehicles(sysids=[1], timeout_s=5)
                good = bytearray(fv.mav.heartbeat_encode(2, 12, 1, 0, 3).pack(fv.mav))
                bad_crc = bytearray(good)
                bad_crc[-1] ^= 0xFF
                for junk in (b"\x00\x01garbage", bytes(bad_crc), bytes(good[:7])):
                    fv.transport.sendto(junk, ("127.0.0.1", port))
                await asyncio.sleep(0.2)
                assert gs.stats.bad_packets >= 2
                await gs.upload_mission(1, items)
                assert len(fv.mission) == len(items)
            finally:
                await fv.stop()

    run(go())


def test_close_cancels_every_task():
    async def go():
        before = asyncio.all_tasks()
        gs = GroundStation("udpin://127.0.0.1:0")
        await gs.start()
        tasks = list(gs._tasks)
        await gs.close()
        assert all(t.done() for t in tasks)
        assert asyncio.all_tasks() - before == set()

    run(go())


def test_serial_link_over_a_pty():
    """A serial URL on one end of a pty; a vehicle written by hand on the other."""
    import os
    import tty

    from pymavlink.dialects.v20 import common as M

    master, slave = os.openpty()
    tty.setraw(master)
    name = os.ttyname(slave)

    async def go():
        veh = M.MAVLink(None, srcSystem=9, srcComponent=1)
        parser = M.MAVLink(None)
        got = []
        loop = asyncio.get_running_loop()

        def readable():
            for m in parser.parse_buffer(os.read(master, 4096)) or []:
                got.append(m)
                if m.get_type() == "MISSION_COUNT":
                    os.write(master, veh.mission_ack_encode(255, 190, 0, 0).pack(veh))

        loop.add_reader(master, readable)
        try:
            async with GroundStation(f"serial://{name}:57600") as gs:
                os.write(master, veh.heartbeat_encode(2, 12, 1, 0, 3).pack(veh))
                await gs.wait_vehicles(sysids=[9], timeout_s=3)
                await _until(lambda: any(m.get_type() == "HEARTBEAT" for m in got), 3)
                assert any(m.get_srcSystem() == 255 for m in got)
        finally:
            loop.remove_reader(master)

    try:
        run(go())
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("direction", ["tcpout", "tcpin"])
def test_tcp_links(direction, scenario, origin):
    """A vehicle on a TCP stream (ArduPilot SITL style), as client or server."""
    from pymavlink.dialects.v20 import common as M

    items = build_mission(PLAN, 0, origin=origin, scenario=scenario, firmware="ardupilot")

    async def vehicle(reader, writer):
        veh = M.MAVLink(None, srcSystem=1, srcComponent=1)
        parser = M.MAVLink(None)
        stored: list = []
        pending: list = []

        def send(msg):
            writer.write(msg.pack(veh))
            veh.seq = (veh.seq + 1) % 256

        send(veh.heartbeat_encode(2, 3, 1, 5, 3))
        while True:
            data = await reader.read(4096)
            if not data:
                return
            for m in parser.parse_buffer(data) or []:
                t = m.get_type()
                if t == "MISSION_COUNT":
                    pending = [None] * m.count
                    stored.clear()
                    send(veh.mission_request_encode(255, 190, 0, 0))  # ArduPilot's legacy request
                elif t == "MISSION_ITEM_INT" and pending and m.seq == len(stored):
                    stored.append(m)
                    if len(stored) < len(pending):
                        send(veh.mission_request_encode(255, 190, len(stored), 0))
                    else:
                        send(veh.mission_ack_encode(255, 190, 0, 0))
                elif t == "MISSION_REQUEST_LIST":
                    send(veh.mission_count_encode(255, 190, len(stored), 0))
                elif t == "MISSION_REQUEST_INT":
                    it = stored[m.seq]
                    send(
                        veh.mission_item_int_encode(
                            255,
                            190,
                            it.seq,
                            it.frame,
                            it.command,
                            it.current,
                            it.autocontinue,
                            it.param1,
                            it.param2,
                            it.param3,
                            it.param4,
                            it.x,
                            it.y,
                            it.z,
                            0,
                        )
                    )
                elif t == "HEARTBEAT":
                    send(veh.heartbeat_encode(2, 3, 1, 5, 3))

    async def go():
        if direction == "tcpout":
            server = await asyncio.start_server(vehicle, "127.0.0.1", 0)
            url = f"tcpout://127.0.0.1:{server.sockets[0].getsockname()[1]}"
            gs = GroundStation(url)
            await gs.start()
            client = None
        else:
            server = None
            gs = GroundStation("tcpin://127.0.0.1:0")
            await gs.start()
            r, w = await asyncio.open_connection("127.0.0.1", gs.local_address[1])
            client = asyncio.create_task(vehicle(r, w))
        try:
            await gs.wait_vehicles(sysids=[1], timeout_s=5)
            assert gs.vehicle_state(1).firmware.value == "ardupilot"
            await gs.upload_mission(1, items)
            assert missions_equal(items, await gs.download_mission(1))
        finally:
            await gs.close()
            if server is not None:
                server.close()
            if client is not None:
                client.cancel()
                await asyncio.gather(client, return_exceptions=True)

    run(go())


def test_duplicate_and_out_of_order_requests_are_answered(scenario, origin):
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            fv = await start_fake(FakeConfig(sysid=1, mess_requests=True), gs.local_address[1])
            try:
                await gs.wait_vehicles(sysids=[1], timeout_s=5)
                await gs.upload_mission(1, items)
                assert [m.seq for m in fv.mission] == list(range(len(items)))
                assert fv.cfg.received.count("MISSION_ITEM_INT") > len(
                    items
                )  # re-asked items were resent
            finally:
                await fv.stop()

    run(go())


def test_a_stalled_upload_restarts_within_its_bound(scenario, origin):
    items = build_mission(PLAN, 0, origin=origin, scenario=scenario)
    to = TransferTimeouts(handshake_s=0.3, item_s=0.05, max_retries=2, transfer_attempts=2)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", timeouts=to) as gs:
            fv = await start_fake(FakeConfig(sysid=1, stall_at=3), gs.local_address[1])
            try:
                await gs.wait_vehicles(sysids=[1], timeout_s=5)
                await gs.upload_mission(1, items)  # attempt 1 stalls at item 3, attempt 2 succeeds
                assert len(fv.mission) == len(items) and fv.cfg.received.count("MISSION_COUNT") == 2
            finally:
                await fv.stop()

    run(go())


@pytest.mark.parametrize("operation", ["upload", "download", "clear"])
def test_a_silent_vehicle_times_out_within_the_bound(operation, scenario, origin):
    from mavlink_bridge.errors import MissionTimeoutError

    items = build_mission(PLAN, 0, origin=origin, scenario=scenario)
    to = TransferTimeouts(handshake_s=0.2, max_retries=5)

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", timeouts=to) as gs:
            fv = await start_fake(FakeConfig(sysid=1, silent=True), gs.local_address[1])
            try:
                await gs.wait_vehicles(sysids=[1], timeout_s=5)
                t0 = time.monotonic()
                with pytest.raises(MissionTimeoutError) as info:
                    if operation == "upload":
                        await gs.upload_mission(1, items)
                    elif operation == "download":
                        await gs.download_mission(1)
                    else:
                        await gs.clear_mission(1)
                elapsed = time.monotonic() - t0
                assert to.dead_link_bound_s - 0.1 <= elapsed <= to.dead_link_bound_s + 0.3
                assert info.value.sysid == 1
                assert {"upload": "upload", "download": "download", "clear": "MISSION_CLEAR_ALL"}[
                    operation
                ] in str(info.value)
                names = {
                    "upload": "MISSION_COUNT",
                    "download": "MISSION_REQUEST_LIST",
                    "clear": "MISSION_CLEAR_ALL",
                }
                assert fv.cfg.received.count(names[operation]) == 6  # the first send and 5 retries
            finally:
                await fv.stop()

    run(go())


def test_event_stream_ends_on_close():
    async def go():
        gs = GroundStation("udpin://127.0.0.1:0")
        await gs.start()
        stream = gs.events()
        nxt = asyncio.ensure_future(stream.__anext__())
        await asyncio.sleep(0.05)
        await gs.close()
        with pytest.raises(StopAsyncIteration):
            await asyncio.wait_for(nxt, 2)

    run(go())
