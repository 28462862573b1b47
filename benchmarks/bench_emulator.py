"""``swarmplan bench emulator``: can one process fly 100 vehicles at 10 Hz telemetry in real time?

Runs the swarm in real time (speedup 1) with a ground-station socket in the same process that
counts GLOBAL_POSITION_INT per vehicle. With ``--fly`` (the default) every vehicle is first
given an endless loop mission over MAVLink, armed and started, so the numbers include the
kinematics, the mission logic and the energy model, not just idle telemetry. After a warm-up it
measures, over ``--duration-s``:

* ``achieved_rate_hz``: GLOBAL_POSITION_INT received per vehicle per wall second (mean);
* ``cpu_fraction_one_core``: process CPU time / wall time (1.0 = one core busy), emulator and
  the counting socket together;
* ``emulator_tick_fraction``: wall share the emulator's tick spent working.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["register", "run_benchmark"]

_GPI_MSGID = 33


def _launch(raw_gcs, sysids: list[int]) -> int:
    """Upload an endless 4-corner loop to every vehicle, arm and start it; returns how many fly."""
    from sim.emulator.testing import M, waypoints

    loop = waypoints(4, alt_m=30.0, spacing_deg=0.0004)
    loop.append(
        dict(
            frame=M.MAV_FRAME_MISSION,
            command=M.MAV_CMD_DO_JUMP,
            current=0,
            autocontinue=1,
            param1=0.0,
            param2=-1.0,
            param3=0.0,
            param4=0.0,
            x=0,
            y=0,
            z=0.0,
        )
    )
    flying = 0
    for sysid in sysids:
        if raw_gcs.upload(sysid, loop, timeout_s=3.0) != M.MAV_MISSION_ACCEPTED:
            continue
        if raw_gcs.command(sysid, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) != M.MAV_RESULT_ACCEPTED:
            continue
        if raw_gcs.command(sysid, M.MAV_CMD_MISSION_START) == M.MAV_RESULT_ACCEPTED:
            flying += 1
    return flying


def run_benchmark(
    *,
    vehicles: int,
    telemetry_hz: float,
    duration_s: float,
    warmup_s: float = 1.0,
    fly: bool = True,
) -> dict:
    import socket
    import time

    from sim.emulator import EmulatorSwarm
    from sim.emulator.testing import RawGcs

    raw = RawGcs()
    gcs = raw.sock
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    counts: dict[int, int] = {}
    packets = 0
    swarm = EmulatorSwarm(
        vehicles, base_port=0, gcs_port=raw.port, telemetry_hz=telemetry_hz, gcs_timeout_s=None
    )
    swarm.start()
    flying = 0
    try:
        if fly:
            raw.discover(list(swarm.ports), timeout_s=5.0)
            flying = _launch(raw, list(swarm.ports))
        gcs.settimeout(0.2)
        end_warm = time.monotonic() + warmup_s
        while time.monotonic() < end_warm:
            try:
                gcs.recv(2048)
            except TimeoutError:
                pass
        ticks0, busy0 = swarm.ticks, swarm.tick_busy_s
        cpu0, wall0 = time.process_time(), time.monotonic()
        end = wall0 + duration_s
        while time.monotonic() < end:
            try:
                data = gcs.recv(2048)
            except TimeoutError:
                continue
            packets += 1
            # MAVLink 2 header: magic, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
            if (
                len(data) >= 10
                and data[0] == 0xFD
                and data[7] | (data[8] << 8) | (data[9] << 16) == _GPI_MSGID
            ):
                counts[data[5]] = counts.get(data[5], 0) + 1
        wall = time.monotonic() - wall0
        cpu = time.process_time() - cpu0
        busy = swarm.tick_busy_s - busy0
        ticks = swarm.ticks - ticks0
        airborne = sum(1 for st in swarm.states().values() if not st.landed)
    finally:
        swarm.stop()
        raw.close()
    return {
        "vehicles": vehicles,
        "telemetry_hz": telemetry_hz,
        "achieved_rate_hz": round(sum(counts.values()) / max(1, vehicles) / wall, 3),
        "cpu_fraction_one_core": round(cpu / wall, 3),
        "emulator_tick_fraction": round(busy / wall, 3),
        "ticks_per_s": round(ticks / wall, 2),
        "packets_per_s": round(packets / wall, 1),
        "vehicles_heard": len(counts),
        "vehicles_flying": flying,
        "vehicles_airborne_at_end": airborne,
        "duration_s": round(wall, 2),
    }


def _bench(args: argparse.Namespace) -> int:
    import json

    out = run_benchmark(
        vehicles=args.vehicles,
        telemetry_hz=args.telemetry_hz,
        duration_s=args.duration_s,
        fly=args.fly,
    )
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:24s} {v}")
    if out["achieved_rate_hz"] < 0.9 * args.telemetry_hz:
        print("bench emulator: telemetry fell below 90 % of the asked rate", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "emulator", help="emulator throughput: N vehicles at a telemetry rate, real time"
    )
    p.add_argument("--vehicles", type=int, default=100, help="vehicles (default 100)")
    p.add_argument(
        "--telemetry-hz", type=float, default=10.0, help="GLOBAL_POSITION_INT rate (default 10)"
    )
    p.add_argument("--duration-s", type=float, default=5.0, help="measured wall time (default 5 s)")
    p.add_argument(
        "--fly",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fly every vehicle on an endless loop mission while measuring (default on)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=_bench)
