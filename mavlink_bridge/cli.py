"""``swarmplan mission build|upload|download`` and ``swarmplan vehicles``: the bridge for operators.

Heavy imports (pymavlink, numpy, MAVSDK) happen inside the handlers. Every mistake a user can
make raises a :class:`sim.errors.SwarmplanError` subclass whose one line names the flag and the
fix; the root CLI prints it and exits 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sim.geo import DEFAULT_ORIGIN as _GEO_DEFAULT

__all__ = ["register", "DEFAULT_ORIGIN"]

#: the origin when neither ``--origin`` nor the scenario's ``area.origin`` gives one: the one
#: default of every command (:data:`sim.geo.DEFAULT_ORIGIN`; ``emulate`` and ``serve`` too)
DEFAULT_ORIGIN = f"{_GEO_DEFAULT.lat_deg},{_GEO_DEFAULT.lon_deg},{_GEO_DEFAULT.alt_amsl_m}"


def _config_error(msg: str):
    from mavlink_bridge.errors import ConfigError

    return ConfigError(msg)


def _signing(args: argparse.Namespace):
    path = getattr(args, "signing_key", None)
    if not path:
        return None
    from mavlink_bridge.signing import SigningConfig

    p = Path(path)
    if not p.is_file():
        raise _config_error(
            f"--signing-key: {p} does not exist; give a file with 64 hex digits or a passphrase"
        )
    from sim.mavlink_signing import signing_key_from_bytes

    try:
        return SigningConfig(key=signing_key_from_bytes(p.read_bytes()))
    except OSError as err:
        raise _config_error(f"--signing-key: cannot read {p}: {_os_reason(err)}") from None
    except ValueError:
        raise _config_error(
            f"--signing-key: {p} is empty; write 64 hex digits or a passphrase"
        ) from None


def _os_reason(err: OSError) -> str:
    """``[Errno 2] No such file or directory: '/x'`` -> ``no such file or directory``."""
    return (err.strerror or str(err)).lower()


def _check_url(url: str) -> None:
    """Parse ``--connect`` before any backend opens it: a bad URL is one line, said once."""
    from mavlink_bridge.transport import parse_url

    parse_url(url)


def _check_timeout(args: argparse.Namespace) -> None:
    t = getattr(args, "timeout_s", None)
    if t is not None and not 0 < t <= 600:
        raise _config_error(f"--timeout-s: {t} must be in (0, 600] seconds")


def _check_sysid(sysid: int) -> None:
    if not 1 <= sysid <= 255:
        raise _config_error(f"--sysid: {sysid} is outside 1..255; vehicles count up from 1")


def _scenario(path: str | None):
    from sim.config import load_scenario

    return load_scenario(path)


# ---- mission build ---------------------------------------------------------------------------


def _build(args: argparse.Namespace) -> int:
    from mavlink_bridge.errors import PlanJsonError
    from mavlink_bridge.formats import write_mission_file
    from mavlink_bridge.geodesy import GeoOrigin
    from mavlink_bridge.mission import build_missions
    from mavlink_bridge.safety import check_mission_safety
    from sim.geo import area_ring_lonlat, scenario_origin

    src = Path(args.plan_json)
    if not src.is_file():
        raise PlanJsonError(
            f"--plan-json: {src} does not exist; write one with `swarmplan plan --json > plan.json`"
        )
    try:
        plan = json.loads(src.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise PlanJsonError(
            f"--plan-json: {src} is not JSON ({err.msg} at line {err.lineno}); "
            "give the output of `swarmplan plan --json`"
        ) from None
    scenario = _scenario(args.scenario)
    if args.origin is not None:
        origin = GeoOrigin.parse(args.origin)
    else:  # the scenario's area.origin, else the one default origin
        o = scenario_origin(scenario)
        origin = GeoOrigin(o.lat_deg, o.lon_deg, o.alt_amsl_m)
    if args.origin_is_center:
        origin = GeoOrigin.from_center(
            origin.lat_deg, origin.lon_deg, scenario=scenario, alt_amsl_m=origin.alt_amsl_m
        )
    if args.acceptance_radius_m is not None and args.acceptance_radius_m <= 0:
        raise _config_error(f"--acceptance-radius-m: {args.acceptance_radius_m} must be > 0 m")
    missions = build_missions(
        plan,
        origin=origin,
        scenario=scenario,
        firmware=args.firmware,
        end=args.end,
        acceptance_radius_m=args.acceptance_radius_m,
    )
    for uid, items in missions.items():  # every item inside the area's fence (plus its margin)
        check_mission_safety(
            items, scenario=scenario, home_lat_lon=None, origin=origin, sysid=uid + 1
        )
    fence_ring = area_ring_lonlat(scenario, origin)
    geofence = [[(lat, lon) for lon, lat in fence_ring[:-1]]]
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise _config_error(f"--out: {out} is a file; give a directory (it is created if missing)")
    written = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        for uid, items in sorted(missions.items()):
            path = write_mission_file(
                out / f"uav-{uid}.{args.format}",
                items,
                firmware=args.firmware,
                cruise_speed_m_s=scenario.uav.speed_m_s,
                home_alt_amsl_m=origin.alt_amsl_m,
                geofence=geofence,
            )
            written.append({"uav": uid, "path": str(path), "items": len(items)})
    except OSError as err:
        raise _config_error(
            f"--out: cannot write to {out} ({_os_reason(err)}); give a directory you may "
            "write to (it is created if missing)"
        ) from None
    if args.json:
        print(
            json.dumps(
                {
                    "origin": [origin.lat_deg, origin.lon_deg, origin.alt_amsl_m],
                    "firmware": args.firmware,
                    "files": written,
                },
                indent=2,
            )
        )
    else:
        for w in written:
            print(f"uav {w['uav']}: {w['items']} items -> {w['path']}")
    return 0


# ---- link commands ---------------------------------------------------------------------------


def _run(coro):
    import asyncio

    return asyncio.run(coro)


async def _connected(args: argparse.Namespace):
    from mavlink_bridge.link import GroundStation

    gs = GroundStation(args.connect, signing=_signing(args))
    await gs.start()
    try:
        await gs.wait_vehicles(sysids=[args.sysid], timeout_s=args.timeout_s)
    except BaseException:
        await gs.close()
        raise
    return gs


def _upload(args: argparse.Namespace) -> int:
    _check_sysid(args.sysid)
    _check_timeout(args)
    _check_url(args.connect)
    from mavlink_bridge.formats import read_mission_file
    from mavlink_bridge.mission import Firmware

    mf = read_mission_file(args.plan)  # read before connecting: a bad file fails fast

    async def go() -> dict:
        import time

        gs = await _connected(args)
        try:
            st = gs.vehicle_state(args.sysid)
            fw = (
                Firmware(args.firmware) if args.firmware != "auto" else (st.firmware or mf.firmware)
            )
            from mavlink_bridge.formats import convert_convention

            alt = mf.home[2] if mf.home else 0.0
            items = convert_convention(mf.items, source=mf.firmware, target=fw, home_alt_amsl_m=alt)
            t0 = time.monotonic()
            await gs.upload_mission(args.sysid, items)
            upload_s = time.monotonic() - t0
            if args.start:
                await gs.fly_mission(args.sysid)
            return {
                "sysid": args.sysid,
                "firmware": fw.value,
                "items": len(items),
                "upload_s": round(upload_s, 4),
                "started": bool(args.start),
            }
        finally:
            await gs.close()

    res = _run(go())
    if args.json:
        print(json.dumps(res))
    else:
        print(
            f"vehicle {res['sysid']}: {res['items']} items uploaded ({res['firmware']}) in {res['upload_s']} s"
            + ("; mission started" if res["started"] else "")
        )
    return 0


def _download(args: argparse.Namespace) -> int:
    _check_sysid(args.sysid)
    _check_timeout(args)
    _check_url(args.connect)
    out = Path(args.out)
    if out.suffix not in (".plan", ".waypoints"):
        raise _config_error(
            f"--out: {out} must end in .plan (QGroundControl) or .waypoints (Mission Planner)"
        )

    async def go():
        gs = await _connected(args)
        try:
            st = gs.vehicle_state(args.sysid)
            items = await gs.download_mission(args.sysid)
            return items, st.firmware
        finally:
            await gs.close()

    from mavlink_bridge.formats import write_mission_file
    from mavlink_bridge.mission import Firmware

    items, fw = _run(go())
    fw = fw or Firmware.PX4
    if not items:
        raise _config_error(
            f"vehicle {args.sysid} has no mission stored; upload one first (swarmplan mission upload)"
        )
    from dataclasses import replace

    # vehicles report current = 0 (ArduPilot) or their own progress: a file starts at item 0
    items = [replace(it, current=1 if k == 0 else 0) for k, it in enumerate(items)]
    try:
        write_mission_file(out, items, firmware=fw)
    except OSError as err:
        raise _config_error(
            f"--out: cannot write {out} ({_os_reason(err)}); give a file in a folder you may "
            "write to"
        ) from None
    print(f"vehicle {args.sysid}: {len(items)} items ({fw.value}) -> {out}")
    return 0


def _vehicles(args: argparse.Namespace) -> int:
    if args.listen_s <= 0 or args.listen_s > 600:
        raise _config_error(f"--listen-s: {args.listen_s} must be in (0, 600] seconds")
    _check_url(args.connect)
    if args.backend == "mavsdk":
        from mavlink_bridge.interop import mavsdk_list_systems

        rows = _run(mavsdk_list_systems(args.connect, listen_s=args.listen_s))
    else:

        async def go():
            import asyncio

            from mavlink_bridge.link import GroundStation

            async with GroundStation(args.connect, signing=_signing(args)) as gs:
                await asyncio.sleep(args.listen_s)
                return [v.to_json() for v in gs.snapshot().vehicles.values()]

        rows = _run(go())
    rows = sorted(rows, key=lambda r: r["sysid"])
    if args.json:
        print(
            json.dumps(
                {
                    "connect": args.connect,
                    "listen_s": args.listen_s,
                    "backend": args.backend,
                    "vehicles": rows,
                },
                indent=2,
            )
        )
        return 0
    if not rows:
        print(f"no vehicles heard on {args.connect} in {args.listen_s} s", file=sys.stderr)
        return 1
    print(
        f"{'sysid':>5} {'firmware':>9} {'mode':>9} {'armed':>5} {'battery':>7} {'lat':>11} {'lon':>11} {'alt_m':>6}"
    )
    for r in rows:
        bat = (
            f"{r['battery_fraction'] * 100:.0f}%" if r.get("battery_fraction") is not None else "-"
        )
        lat = f"{r['lat_deg']:.6f}" if r.get("lat_deg") is not None else "-"
        lon = f"{r['lon_deg']:.6f}" if r.get("lon_deg") is not None else "-"
        alt = f"{r['relative_altitude_m']:.1f}" if r.get("relative_altitude_m") is not None else "-"
        print(
            f"{r['sysid']:>5} {str(r.get('firmware') or '-'):>9} {str(r.get('mode') or '-'):>9} "
            f"{'yes' if r.get('armed') else 'no':>5} {bat:>7} {lat:>11} {lon:>11} {alt:>6}"
        )
    return 0


# ---- registration ----------------------------------------------------------------------------


def _link_args(p: argparse.ArgumentParser, *, sysid: bool = True) -> None:
    p.add_argument(
        "--connect",
        required=True,
        metavar="URL",
        help="udpin://0.0.0.0:14550, udpout://HOST:PORT, tcpout://HOST:PORT, serial:///dev/ttyUSB0:57600",
    )
    if sysid:
        p.add_argument(
            "--sysid", type=int, required=True, help="the vehicle's MAVLink system id (1..255)"
        )
        p.add_argument(
            "--timeout-s",
            type=float,
            default=10.0,
            help="wait this long for its heartbeat (default 10)",
        )
    p.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing: file with 64 hex digits, 32 raw bytes or a passphrase",
    )


def register(sub: argparse._SubParsersAction) -> None:
    mission = sub.add_parser("mission", help="build, upload and download MAVLink missions")
    msub = mission.add_subparsers(dest="mission_cmd", metavar="WHAT", required=True)

    b = msub.add_parser("build", help="plan JSON -> one .plan/.waypoints file per UAV")
    b.add_argument(
        "--plan-json", required=True, metavar="FILE", help="output of `swarmplan plan --json`"
    )
    b.add_argument(
        "--out", required=True, metavar="DIR", help="directory for uav-<id>.plan|.waypoints"
    )
    b.add_argument(
        "--origin",
        default=None,
        metavar="LAT,LON[,ALT_M]",
        help="WGS84 of the area's south-west corner and its ground altitude AMSL (default: the "
        f"scenario's area.origin, else {DEFAULT_ORIGIN})",
    )
    b.add_argument(
        "--origin-is-center",
        action="store_true",
        help="--origin is the area's centre, not its SW corner",
    )
    b.add_argument(
        "--firmware",
        choices=["px4", "ardupilot"],
        default="px4",
        help="seq 0 first item (px4) or home (ardupilot)",
    )
    b.add_argument(
        "--format",
        choices=["plan", "waypoints"],
        default="plan",
        help="QGroundControl or Mission Planner file",
    )
    b.add_argument(
        "--end",
        choices=["rtl", "land"],
        default="rtl",
        help="after the last waypoint (default rtl)",
    )
    b.add_argument(
        "--acceptance-radius-m",
        type=float,
        default=None,
        help="waypoint acceptance radius (default: cell/10, <= 5 m)",
    )
    b.add_argument(
        "--scenario",
        default=None,
        metavar="FILE",
        help="the scenario the plan was made for (default: the paper's)",
    )
    b.add_argument("--json", action="store_true", help="print JSON")
    b.set_defaults(func=_build)

    u = msub.add_parser("upload", help="upload a .plan/.waypoints to one vehicle")
    _link_args(u)
    u.add_argument(
        "--plan",
        required=True,
        metavar="FILE",
        help=".plan (QGroundControl) or .waypoints (Mission Planner)",
    )
    u.add_argument(
        "--firmware",
        choices=["auto", "px4", "ardupilot"],
        default="auto",
        help="seq convention on the wire (default: from the vehicle's heartbeat)",
    )
    u.add_argument("--start", action="store_true", help="then arm, take off and start the mission")
    u.add_argument("--json", action="store_true", help="print JSON")
    u.set_defaults(func=_upload)

    d = msub.add_parser("download", help="download a vehicle's mission to a file")
    _link_args(d)
    d.add_argument("--out", required=True, metavar="FILE", help="FILE.plan or FILE.waypoints")
    d.set_defaults(func=_download)

    v = sub.add_parser("vehicles", help="list the vehicles on a MAVLink link (live)")
    _link_args(v, sysid=False)
    v.add_argument("--listen-s", type=float, default=3.0, help="listen this long (default 3 s)")
    v.add_argument(
        "--backend",
        choices=["pymavlink", "mavsdk"],
        default="pymavlink",
        help="pymavlink (full state) or MAVSDK (an independent check: sysid, autopilot, type)",
    )
    v.add_argument("--json", action="store_true", help="print JSON")
    v.set_defaults(func=_vehicles)
