"""``swarmplan bench bridge``: mission upload time and telemetry ingest rate of the bridge.

Prints ``{"upload_s_7x25", "telemetry_msgs_per_s", "pymavlink_parse_msgs_per_s", ...}``:

* ``upload_s_7x25``: wall time to upload a 25-item mission to each of 7 emulated vehicles
  (``sim.emulator``, loopback UDP, no loss) at once, the median of ``--repeats`` uploads.
  Target: <= 0.5 s.
* ``telemetry_msgs_per_s``: messages per second through the ground station's receive path
  (pymavlink parse + routing + state update + cell mapping + event checks), fed with the
  datagrams 7 vehicles send (HEARTBEAT, GLOBAL_POSITION_INT at 10x, SYS_STATUS,
  BATTERY_STATUS, MISSION_CURRENT, GPS_RAW_INT, EXTENDED_SYS_STATE), without sockets.
* ``pymavlink_parse_msgs_per_s``: pymavlink's ``parse_buffer`` alone on the same datagrams.
  Target: ingest >= 80 % of it (``ingest_vs_parse``).
* ``telemetry_stream_msgs_per_s``: the receive path of a byte-stream link (TCP, serial), which
  needs pymavlink's stream parser: for comparison only.

Ingest beats the bare parse on UDP because each datagram's frames are cut out and decoded
directly, skipping pymavlink's byte-by-byte stream parser (see ``GroundStation._on_datagram``).
"""

from __future__ import annotations

import argparse
import time

__all__ = ["register", "run"]

_SNAKE = [(r, c if (4 - r) % 2 == 0 else 4 - c) for r in range(4, -1, -1) for c in range(5)]


def _telemetry_datagrams(n_vehicles: int, seconds: int, origin) -> list[tuple[int, bytes]]:
    from pymavlink.dialects.v20 import common as M

    out: list[tuple[int, bytes]] = []
    encs = {s: M.MAVLink(None, srcSystem=s, srcComponent=1) for s in range(1, n_vehicles + 1)}

    def add(s, msg):
        enc = encs[s]
        out.append((s, bytes(msg.pack(enc))))
        enc.seq = (enc.seq + 1) % 256

    px4_mission = (4 << 16) | (4 << 24)
    for t in range(seconds):
        for s, enc in encs.items():
            add(s, enc.heartbeat_encode(2, 12, 1 | 128, px4_mission, 4))
            add(s, enc.sys_status_encode(0, 0, 0, 500, 15800, 1200, 80, 0, 0, 0, 0, 0, 0))
            add(s, enc.battery_status_encode(0, 0, 1, 2500, [3950] * 10, 1200, -1, -1, 80))
            add(s, enc.mission_current_encode(3, 25, 3, 0))
            add(
                s,
                enc.gps_raw_int_encode(
                    t * 1_000_000,
                    3,
                    int(origin.lat_deg * 1e7),
                    int(origin.lon_deg * 1e7),
                    100_000,
                    100,
                    100,
                    1000,
                    0,
                    12,
                ),
            )
            add(s, enc.extended_sys_state_encode(0, 2))
            for k in range(10):
                lat = int((origin.lat_deg + 0.0005 * s + 0.00001 * (t * 10 + k)) * 1e7)
                lon = int((origin.lon_deg + 0.0007 * s) * 1e7)
                add(
                    s,
                    enc.global_position_int_encode(
                        t * 1000 + k * 100, lat, lon, 588_000, 100_000, 1000, 0, 0, 9000
                    ),
                )
    return out


def _ingest_rate(datagrams, *, scenario, origin, seconds: float) -> tuple[float, float, float]:
    from pymavlink.dialects.v20 import common as M

    from mavlink_bridge.link import GroundStation

    peers = {s: ("127.0.0.1", 20000 + s) for s, _ in datagrams}
    # pymavlink alone: one parser per vehicle, as the ground station keeps one per peer
    best_parse = 0.0
    best_ingest = 0.0
    best_stream = 0.0
    for _ in range(3):
        parsers = {s: M.MAVLink(None) for s in peers}
        n, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds / 6:
            for s, d in datagrams:
                n += len(parsers[s].parse_buffer(d) or ())
        best_parse = max(best_parse, n / (time.perf_counter() - t0))

        gs = GroundStation("udpin://127.0.0.1:0", scenario=scenario, origin=origin)
        feed = gs._on_datagram  # what a UDP link calls per datagram
        n0 = gs.stats.rx_msgs
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds / 6:
            for s, d in datagrams:
                feed(d, peers[s])
        best_ingest = max(best_ingest, (gs.stats.rx_msgs - n0) / (time.perf_counter() - t0))
        assert len(gs.vehicles()) == len(peers) and gs.vehicle_state(1).cell is not None

        gs = GroundStation("udpin://127.0.0.1:0", scenario=scenario, origin=origin)
        feed = gs._on_data  # what a TCP or serial link calls: pymavlink's stream parser
        n0 = gs.stats.rx_msgs
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds / 6:
            for s, d in datagrams:
                feed(d, peers[s])
        best_stream = max(best_stream, (gs.stats.rx_msgs - n0) / (time.perf_counter() - t0))
    return best_ingest, best_parse, best_stream


async def _upload_times(*, repeats: int, scenario, origin) -> list[float]:
    import asyncio

    from mavlink_bridge.link import GroundStation
    from mavlink_bridge.mission import build_mission, missions_equal
    from sim.emulator import EmulatorSwarm

    plan = {"grid": [5, 5], "uavs": [{"id": 0, "cells": [list(c) for c in _SNAKE[:24]]}]}
    items = build_mission(plan, 0, origin=origin, scenario=scenario)
    assert len(items) == 25
    times = []
    async with GroundStation("udpin://127.0.0.1:0") as gs:
        listening = gs.local_address
        if listening is None:  # udpin always binds; None would be a ground station bug
            raise RuntimeError("bench_bridge: the ground station did not bind a port")
        async with EmulatorSwarm(
            7,
            base_port=0,
            gcs_port=listening[1],
            home_lat_lon=(origin.lat_deg, origin.lon_deg),
            speedup=50.0,
            scenario=scenario,
        ):
            await gs.wait_vehicles(7, timeout_s=15)
            for _ in range(repeats):
                t0 = time.perf_counter()
                await asyncio.gather(*[gs.upload_mission(s, items) for s in range(1, 8)])
                times.append(time.perf_counter() - t0)
            back = await gs.download_mission(7)
            assert missions_equal(items, back)
    return times


def run(*, repeats: int = 5, seconds: float = 3.0) -> dict:
    import asyncio
    import statistics

    from mavlink_bridge.geodesy import GeoOrigin
    from sim.config import Scenario

    sc = Scenario()
    origin = GeoOrigin(47.397742, 8.545594, 488.0)
    times = asyncio.run(
        asyncio.wait_for(_upload_times(repeats=repeats, scenario=sc, origin=origin), 120)
    )
    datagrams = _telemetry_datagrams(7, 10, origin)
    ingest, parse, stream = _ingest_rate(datagrams, scenario=sc, origin=origin, seconds=seconds)
    return {
        "upload_s_7x25": round(statistics.median(times), 4),
        "telemetry_msgs_per_s": round(ingest, 1),
        "pymavlink_parse_msgs_per_s": round(parse, 1),
        "ingest_vs_parse": round(ingest / parse, 3),
        "telemetry_stream_msgs_per_s": round(stream, 1),
        "upload_s_all": [round(t, 4) for t in times],
        "telemetry_datagrams": len(datagrams),
        "targets": {"upload_s_7x25": 0.5, "ingest_vs_parse": 0.8},
    }


def _main(args: argparse.Namespace) -> int:
    from sim.jsonio import dumps

    if args.repeats < 1 or args.seconds <= 0:
        from mavlink_bridge.errors import ConfigError

        raise ConfigError("--repeats must be >= 1 and --seconds > 0")
    out = run(repeats=args.repeats, seconds=args.seconds)
    if args.json:
        print(dumps(out, indent=None))
    else:
        for k, v in out.items():
            print(f"{k:28s} {v}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "bridge", help="mission upload time (7 x 25 items) and telemetry ingest rate"
    )
    p.add_argument("--repeats", type=int, default=5, help="uploads timed (median reported)")
    p.add_argument(
        "--seconds", type=float, default=3.0, help="time spent measuring ingest and parse"
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=_main)
