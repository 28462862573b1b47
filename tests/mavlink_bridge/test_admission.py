"""Only our vehicles (issue 12 §2): over loopback UDP, a stranger's datagram registers nothing,
the allow-list admits only its system ids, a vehicle stays pinned to the address of its first
heartbeat (a spoofed heartbeat from elsewhere is an event, never a switch), a flood of garbage
is counted and skipped, and an RTL to several vehicles reports each one's acknowledged outcome.
"""

from __future__ import annotations

import asyncio
import socket
import time

from fake_vehicle import FakeConfig, start_fake

from mavlink_bridge.events import EventKind
from mavlink_bridge.link import GroundStation
from mavlink_bridge.operations import OutcomeKind


def run(coro, timeout_s: float = 30.0):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def _until(pred, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.02)


def _udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(s: socket.socket) -> int:
    n = 0
    while True:
        try:
            s.recvfrom(65535)
        except BlockingIOError:
            return n
        n += 1


def test_a_strangers_datagram_registers_nothing():
    """50 senders of one byte each get no GCS heartbeat back and are no broadcast target."""

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", heartbeat_hz=20.0) as gs:
            port = gs.local_address[1]
            strangers = [_udp_socket() for _ in range(50)]
            try:
                for s in strangers:
                    s.sendto(b"\x00", ("127.0.0.1", port))
                await _until(lambda: gs.stats.rx_datagrams >= 50)
                await asyncio.sleep(0.3)  # six GCS heartbeats at 20 Hz
                got = sum(_drain(s) for s in strangers)
                assert got == 0, f"{got} datagrams sent back to strangers"
                assert gs._transport.peers == []
                assert gs.vehicles() == []
                assert gs.stats.stranger_datagrams >= 50 and gs.stats.bad_packets >= 50
            finally:
                for s in strangers:
                    s.close()

    run(go())


def test_the_allow_list_admits_only_its_sysids():
    async def go():
        async with GroundStation("udpin://127.0.0.1:0", admit_sysids=[1, 2]) as gs:
            port = gs.local_address[1]
            ours = await start_fake(FakeConfig(sysid=1), port)
            theirs = await start_fake(FakeConfig(sysid=77), port)
            try:
                await gs.wait_vehicles(sysids=[1], timeout_s=5)
                await _until(lambda: gs.stats.unknown_sysid_msgs >= 3)
                assert gs.vehicles() == [1]
                assert [e.sysid for e in gs.event_history if e.kind is EventKind.JOINED] == [1]
            finally:
                await ours.stop()
                await theirs.stop()

    run(go())


def test_a_vehicle_stays_pinned_to_its_first_address():
    """A second talker with vehicle 1's sysid (a spoofed heartbeat) is refused: one
    ``address_refused`` event, its messages dropped and counted; commands still go to the
    first address, and the impostor gets nothing."""

    async def go():
        async with GroundStation("udpin://127.0.0.1:0", heartbeat_hz=10.0) as gs:
            port = gs.local_address[1]
            real = await start_fake(FakeConfig(sysid=1), port)
            try:
                await gs.wait_vehicles(sysids=[1], timeout_s=5)
                pinned = gs._vehicles[1].peer
                impostor = await start_fake(FakeConfig(sysid=1, command_result=0), port)
                try:
                    await _until(lambda: gs._vehicles[1].counters.dropped >= 3)
                    refused = [e for e in gs.event_history if e.kind is EventKind.ADDRESS_REFUSED]
                    assert len(refused) == 1 and refused[0].sysid == 1
                    assert refused[0].detail["pinned"] == f"{pinned[0]}:{pinned[1]}"
                    assert gs._vehicles[1].peer == pinned
                    impostor.cfg.received.clear()
                    await gs.return_to_launch(1)
                    assert real.commands and real.commands[-1][0] == 20  # NAV_RETURN_TO_LAUNCH
                    await asyncio.sleep(0.3)
                    assert "COMMAND_LONG" not in impostor.cfg.received
                    assert "HEARTBEAT" not in impostor.cfg.received  # not a broadcast target
                    c = gs.link_counters()
                    assert c["vehicles"][1]["dropped"] >= 3
                    assert c["link"]["foreign_address_msgs"] >= 3
                    # the operator may re-pin: the next heartbeat, from wherever, pins it again
                    gs.repin(1)
                    await _until(lambda: gs._vehicles[1].peer is not None)
                finally:
                    await impostor.stop()
            finally:
                await real.stop()

    run(go())


def test_garbage_is_counted_per_vehicle_and_skipped():
    """Garbage from a vehicle's own address counts as its parse errors; garbage from strangers
    as the link's; the vehicle's next heartbeat still lands."""

    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            port = gs.local_address[1]
            fv = await start_fake(FakeConfig(sysid=4), port)
            stranger = _udp_socket()
            try:
                await gs.wait_vehicles(sysids=[4], timeout_s=5)
                for k in range(200):
                    fv.transport.sendto(bytes([0xFD, 9, 0, 0]) + bytes(k % 7), ("127.0.0.1", port))
                    stranger.sendto(b"\xfe\x09garbage" * 5, ("127.0.0.1", port))
                await _until(lambda: gs._vehicles[4].counters.parse_errors >= 200)
                c = gs.link_counters()
                assert c["vehicles"][4]["parse_errors"] >= 200
                assert c["link"]["stranger_datagrams"] >= 200
                before = gs._vehicles[4].msgs
                await _until(lambda: gs._vehicles[4].msgs > before)
                assert gs.vehicle_state(4).link.connected
            finally:
                stranger.close()
                await fv.stop()

    run(go())


def test_return_all_reports_each_vehicles_outcome():
    async def go():
        async with GroundStation("udpin://127.0.0.1:0") as gs:
            port = gs.local_address[1]
            yes = await start_fake(FakeConfig(sysid=1), port)
            no = await start_fake(FakeConfig(sysid=2, command_result=4), port)  # FAILED
            mute = await start_fake(FakeConfig(sysid=3, silent=True), port)
            try:
                await gs.wait_vehicles(sysids=[1, 2, 3], timeout_s=5)
                out = await gs.return_all([1, 2, 3, 9], timeout_s=3.0)
                assert {s: o.kind for s, o in out.items()} == {
                    1: OutcomeKind.ACCEPTED,
                    2: OutcomeKind.DENIED,
                    3: OutcomeKind.NO_ACK,
                    9: OutcomeKind.NOT_ON_LINK,
                }
                assert out[1].confirmed and not out[2].confirmed
                assert out[2].detail == "MAV_RESULT_FAILED"
                assert out[3].to_json()["confirmed"] is False
            finally:
                for f in (yes, no, mute):
                    await f.stop()

    run(go(), timeout_s=40)
