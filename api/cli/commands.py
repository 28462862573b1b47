"""``swarmplan serve`` and ``swarmplan demo``: the control center from the command line.

Heavy imports (FastAPI, the planner, the emulator) happen inside the handlers so that
``swarmplan --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


#: serve's link flags -> the Settings field each sets
_LINK_FLAGS = {"vehicles": "vehicles", "mavlink_signing": "mavlink_signing"}


def _link_flags_as_env(args: argparse.Namespace) -> None:
    """``--vehicles`` and ``--mavlink-signing`` reach the settings through their
    ``SWARMPLAN_*`` variables where :data:`api.cli.preflight.SERVE_FLAGS` does not list them."""
    import os

    from api.cli.preflight import SERVE_FLAGS

    for arg, field in _LINK_FLAGS.items():
        value = getattr(args, arg, None)
        if value is not None and field not in SERVE_FLAGS:
            os.environ[f"SWARMPLAN_{field.upper()}"] = str(value)


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from api.cli.preflight import check_serve
    from api.main import create_app, quiet_startup_errors

    _link_flags_as_env(args)
    # settings, planners, ports and the database, checked before anything is printed: one
    # line per problem naming the flag or SWARMPLAN_* variable (api.cli.preflight)
    settings = check_serve(args)
    app = create_app(settings)
    key = app.state.generated_api_key
    host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
    print(
        f"swarmplan control center on http://{host}:{settings.port}/  (OpenAPI: /docs)",
        file=sys.stderr,
    )
    if key:
        # printed once, here, and never logged; the page takes it in its URL: /#key=KEY
        print(
            f"no SWARMPLAN_API_KEYS set; this run's API key: {key}\n"
            f"  dashboard: http://{host}:{settings.port}/#key={key}\n"
            f"  REST: send 'Authorization: Bearer {key}'",
            file=sys.stderr,
        )
    quiet_startup_errors()
    try:
        uvicorn.run(
            app,
            host=settings.host,
            port=settings.port,
            log_level="info" if args.verbose else "warning",
        )
    except SystemExit as err:  # uvicorn exits 3 when the startup failed (the reason is logged)
        return int(err.code or 0)
    return 0


def _demo(args: argparse.Namespace) -> int:
    from api.cli.demo import run_demo

    return run_demo(
        as_json=args.json,
        speedup=args.speedup,
        timeout_s=args.timeout_s,
        planner=args.planner,
        verbose=bool(args.verbose),
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "serve",
        help="run the control-center service (REST, WebSocket, dashboard)",
        description="Run the control center. Settings come from SWARMPLAN_* variables "
        "and .env (see .env.example); these flags override them.",
    )
    p.add_argument(
        "--emulate",
        type=int,
        default=None,
        metavar="N",
        help="also run the built-in emulator with N vehicles",
    )
    p.add_argument(
        "--recharge-on-land",
        action="store_true",
        default=None,
        help="the built-in emulator swaps a vehicle's battery whenever it is on the ground and "
        "disarmed (demos; otherwise POST /vehicles/{sysid}/recharge)",
    )
    p.add_argument("--host", default=None, help="address to bind (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=None, help="HTTP port (default 8000)")
    p.add_argument(
        "--speedup", type=float, default=None, help="emulator time acceleration (default 1)"
    )
    p.add_argument("--planner", default=None, help="default planner of new missions (default pomo)")
    p.add_argument(
        "--database-url", default=None, help="SQLAlchemy URL (default sqlite:///swarmplan.db)"
    )
    p.add_argument(
        "--mavlink-url",
        default=None,
        help="ground-station link (default udpin://127.0.0.1:14550, loopback only; "
        "udpin://0.0.0.0:14550 takes vehicles from other machines)",
    )
    p.add_argument(
        "--vehicles",
        default=None,
        metavar="IDS",
        help="allow-list of vehicle system ids, e.g. 1,2,3 or 1-10 (default: any vehicle); "
        "each is pinned to the address of its first heartbeat",
    )
    p.add_argument(
        "--mavlink-signing",
        default=None,
        choices=["auto", "on", "off"],
        help="MAVLink 2 signing (default auto: on with --emulate, with a key generated beside "
        "the database, mode 0600, or with SWARMPLAN_SIGNING_KEY_FILE; off for real autopilots "
        "that have no key)",
    )
    p.add_argument(
        "--firmware",
        default=None,
        choices=["px4", "ardupilot"],
        help="mission conventions of the autopilots (default px4)",
    )
    p.add_argument(
        "--kinematics",
        default=None,
        choices=["point", "firmware"],
        help="point: the paper's point mass; firmware: plan (and emulate) a copter at the "
        "firmware's defaults (acceleration, climb, stop at waypoints)",
    )
    p.set_defaults(func=_serve)

    d = subparsers.add_parser(
        "demo",
        help="end-to-end demo: 4 UAVs, a 5th joins, 2 leave (4 -> 5 -> 3)",
        description="Start the service with the built-in emulator on loopback, fly the paper's "
        "mission with 4 UAVs while a 5th joins and two leave, and print a summary.",
    )
    d.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    d.add_argument(
        "--speedup", type=float, default=10.0, help="emulator time acceleration (default 10)"
    )
    d.add_argument(
        "--planner",
        default=None,
        help="planner (default: the service's, pomo, falling back to greedy)",
    )
    d.add_argument(
        "--timeout-s",
        type=float,
        default=180.0,
        help="wall-time bound of the demo (default 180; a fresh machine compiles first)",
    )
    d.set_defaults(func=_demo)
