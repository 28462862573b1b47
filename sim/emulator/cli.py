"""``swarmplan emulate``: run N emulated vehicles until Ctrl-C.

Module imports stay light; the emulator itself is imported inside the handler.
"""

from __future__ import annotations

import argparse
import sys

from sim.geo import DEFAULT_ORIGIN
from sim.mavlink_enums import Firmware

__all__ = ["register"]


def _home(text: str) -> tuple[float, float]:
    try:
        lat_s, lon_s = text.split(",")
        lat, lon = float(lat_s), float(lon_s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON (e.g. 25.3,51.5)") from None
    if not (-89 <= lat <= 89 and -180 <= lon <= 180):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a position; latitude -89..89, longitude -180..180"
        )
    return lat, lon


def _check_args(args: argparse.Namespace) -> None:
    """Every numeric flag in range, each problem one clause naming the flag and the fix."""
    import math

    problems = []
    n = args.vehicles
    if not 1 <= n <= 255:
        problems.append(f"--vehicles: {n} is outside 1..255 (one MAVLink sysid each, from 1)")
    top = 65535 - max(n, 1) + 1
    if args.base_port != 0 and not 1 <= args.base_port <= top:
        problems.append(
            f"--base-port: {args.base_port} leaves no room for {n} UDP ports; give 1..{top} or 0 (free ports)"
        )
    if not 0 <= args.gcs_port <= 65535:
        problems.append(f"--gcs-port: {args.gcs_port} is not a UDP port; give 1..65535 or 0 (none)")
    if args.control_port is not None and not 0 <= args.control_port <= 65535:
        problems.append(
            f"--control-port: {args.control_port} is not a TCP port; give 1..65535 or 0 (any free port)"
        )
    if not (math.isfinite(args.speedup) and 0 < args.speedup <= 10_000):
        problems.append(
            f"--speedup: {args.speedup:g} must be in (0, 10000] simulated seconds per wall second"
        )
    if not (math.isfinite(args.telemetry_hz) and 0 < args.telemetry_hz <= 100):
        problems.append(f"--telemetry-hz: {args.telemetry_hz:g} must be in (0, 100] Hz")
    if not math.isfinite(args.gcs_timeout_s):
        problems.append(
            f"--gcs-timeout-s: {args.gcs_timeout_s} must be a number of seconds (0: off)"
        )
    if not math.isfinite(args.recharge_s):
        problems.append(
            f"--recharge-s: {args.recharge_s} must be a number of seconds (<0: never rejoin)"
        )
    if not (math.isfinite(args.estimator_ready_s) and args.estimator_ready_s >= 0):
        problems.append(
            f"--estimator-ready-s: {args.estimator_ready_s:g} must be >= 0 simulated seconds"
        )
    if args.seed < 0:
        problems.append(f"--seed: {args.seed} must be >= 0")
    if problems:
        from sim.emulator import EmulatorError

        raise EmulatorError("; ".join(problems))


def _emulate(args: argparse.Namespace) -> int:
    import signal
    import threading

    _check_args(args)
    from sim.emulator import EmulatorSwarm, MissionEndAction, load_signing_key

    key = load_signing_key(args.signing_key) if args.signing_key else None
    swarm = EmulatorSwarm(
        args.vehicles,
        base_port=args.base_port,
        gcs_host=args.gcs_host,
        gcs_port=None if args.gcs_port == 0 else args.gcs_port,
        bind_host=args.bind_host,
        home_lat_lon=args.home,
        speedup=args.speedup,
        scenario=args.scenario,
        signing_key=key,
        signing_state_file=args.signing_state,
        telemetry_hz=args.telemetry_hz,
        gcs_timeout_s=None if args.gcs_timeout_s <= 0 else args.gcs_timeout_s,
        recharge_s=None if args.recharge_s < 0 else args.recharge_s,
        seed=args.seed,
        control_port=args.control_port,
        mission_end_action=None
        if args.mission_end == "firmware"
        else MissionEndAction(args.mission_end),
        firmware=args.firmware,
        estimator_ready_s=args.estimator_ready_s,
        kinematics=args.kinematics,
    )
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        swarm.start()
        ports = swarm.ports
        lo, hi = min(ports.values(), default=0), max(ports.values(), default=0)
        where = (
            f"{lo}-{hi}"
            if args.base_port
            else ",".join(f"{k}:{v}" for k, v in sorted(ports.items()))
        )
        print(
            f"swarmplan emulate: {len(ports)} vehicles (sysid 1..{len(ports)}) on UDP {args.bind_host}:{where}, "
            f"sending to {args.gcs_host}:{args.gcs_port}, speedup {args.speedup:g}"
            + (", signed" if key else "")
            + (f", control http://127.0.0.1:{swarm.control_port}" if swarm.control_port else ""),
            file=sys.stderr,
            flush=True,
        )
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        swarm.stop()
        signal.signal(signal.SIGTERM, previous)
        print("swarmplan emulate: stopped", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "emulate",
        help="run N emulated PX4-like MAVLink vehicles (UDP, PX4 SITL ports) until Ctrl-C",
        description="Kinematic MAVLink 2 UAV swarm: vehicle i (sysid i) listens on BASE_PORT+i-1 "
        "and sends to the ground station at GCS_HOST:GCS_PORT.",
    )
    p.add_argument("--vehicles", type=int, required=True, help="number of vehicles (sysids 1..N)")
    p.add_argument(
        "--base-port",
        type=int,
        default=14540,
        help="UDP port of sysid 1 (default 14540; 0: free ports)",
    )
    p.add_argument(
        "--gcs-port",
        type=int,
        default=14550,
        help="ground-station UDP port (default 14550; 0: none)",
    )
    p.add_argument(
        "--gcs-host", default="127.0.0.1", help="ground-station host (default 127.0.0.1)"
    )
    p.add_argument(
        "--bind-host", default="127.0.0.1", help="address the vehicles bind to (0.0.0.0: all)"
    )
    p.add_argument(
        "--home",
        type=_home,
        default=(DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg),
        help="LAT,LON of the area's south-west corner",
    )
    p.add_argument(
        "--speedup", type=float, default=1.0, help="simulated seconds per wall second (default 1)"
    )
    p.add_argument(
        "--signing-key",
        default=None,
        help="file with a MAVLink 2 key (64 hex digits or a passphrase)",
    )
    p.add_argument(
        "--signing-state",
        default=None,
        help="JSON file keeping signing timestamps across restarts (replays stay replays)",
    )
    p.add_argument(
        "--scenario",
        default=None,
        help="scenario YAML/JSON (speed, power, battery); default the paper's",
    )
    p.add_argument(
        "--telemetry-hz", type=float, default=10.0, help="GLOBAL_POSITION_INT rate (default 10)"
    )
    p.add_argument(
        "--gcs-timeout-s", type=float, default=10.0, help="GCS heartbeat loss before RTL (0: off)"
    )
    p.add_argument(
        "--recharge-s", type=float, default=60.0, help="simulated recharge time (<0: never rejoin)"
    )
    p.add_argument(
        "--mission-end",
        choices=["firmware", "rtl", "land", "hold"],
        default="firmware",
        help="after the last item (firmware: PX4 loiters, ArduCopter hovers in AUTO)",
    )
    p.add_argument(
        "--firmware",
        choices=[str(f) for f in Firmware],
        default=str(Firmware.PX4),
        help="autopilot personality: heartbeat, modes, mission semantics (sim/emulator/firmware.py)",
    )
    p.add_argument(
        "--kinematics",
        choices=["point", "firmware"],
        default="point",
        help="point: the paper's constant speeds; firmware: the autopilot's default speed, "
        "acceleration, climb rate and acceptance radius, stopping at every waypoint",
    )
    p.add_argument(
        "--estimator-ready-s",
        type=float,
        default=0.0,
        help="simulated seconds after boot before a vehicle has a position estimate and may arm",
    )
    p.add_argument(
        "--control-port",
        type=int,
        default=None,
        help="HTTP control port on 127.0.0.1 (kill/spawn/fault)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the fault random generator")
    p.set_defaults(func=_emulate)
