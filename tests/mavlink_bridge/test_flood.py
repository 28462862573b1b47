"""Garbage on the link (issue 12 §5): 10,000 random datagrams/s from another process, for a
bounded 6 s, while three vehicles send their 1 Hz heartbeats: no vehicle is declared lost, the
garbage is read and counted (not left to overflow the kernel buffer), and the link still
answers a command. The full 30 s during a flying mission is ``bench api``'s
(``garbage_false_left_events``)."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

from fake_vehicle import FakeConfig, start_fake

from mavlink_bridge.events import EventKind
from mavlink_bridge.link import GroundStation

ROOT = Path(__file__).resolve().parents[2]
FLOOD_S = 6.0
RATE = 10_000


def test_a_garbage_flood_loses_no_vehicle():
    async def go():
        async with GroundStation("udpin://127.0.0.1:0", heartbeat_timeout_s=2.5) as gs:
            port = gs.local_address[1]
            fakes = [await start_fake(FakeConfig(sysid=s), port) for s in (1, 2, 3)]
            try:
                await gs.wait_vehicles(sysids=[1, 2, 3], timeout_s=5)
                proc = await asyncio.create_subprocess_exec(
                    sys.executable,
                    "-m",
                    "benchmarks.garbage",
                    "--port",
                    str(port),
                    "--rate",
                    str(RATE),
                    "--seconds",
                    str(FLOOD_S),
                    cwd=str(ROOT),
                    stdout=subprocess.PIPE,
                )
                t0 = time.monotonic()
                msgs0 = {s: gs._vehicles[s].msgs for s in (1, 2, 3)}
                out, _ = await asyncio.wait_for(proc.communicate(), FLOOD_S + 20)
                await asyncio.sleep(1.0)  # what was queued is read
                report = json.loads(out)
                left = [e for e in gs.event_history if e.kind is EventKind.LEFT]
                assert left == [], f"false left events under {report}: {left}"
                assert all(gs.vehicle_state(s).link.connected for s in (1, 2, 3))
                # the vehicles' telemetry kept landing during the flood (5 Hz each)
                elapsed = time.monotonic() - t0
                for s in (1, 2, 3):
                    assert gs._vehicles[s].msgs - msgs0[s] >= 2 * elapsed, (s, elapsed)
                c = gs.link_counters()["link"]
                assert report["sent"] >= 0.8 * RATE * FLOOD_S, report
                # read and counted, not dropped unseen by the kernel (a loaded machine may lose
                # some in its buffer: at least half must be seen)
                assert c["stranger_datagrams"] >= 0.5 * report["sent"], (c, report)
                assert c["bad_packets"] > 0 and gs.vehicles() == [1, 2, 3]
                assert c["heartbeat_losses"] == 0, c
                await gs.return_to_launch(2)  # the link still works both ways
                assert fakes[1].commands[-1][0] == 20
            finally:
                for f in fakes:
                    await f.stop()

    asyncio.run(asyncio.wait_for(go(), 60))
