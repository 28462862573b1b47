"""``swarmplan demo``: the whole product in one command, on loopback.

1. Start the service (a real HTTP server on a free loopback port, a temporary SQLite database)
   with the built-in emulator flying 4 vehicles, time-accelerated.
2. ``POST /missions`` the paper's mission (5 x 5 cells, three strategic cells) for the 4 UAVs.
3. When a quarter of the plan is flown, a 5th vehicle joins (the service replans, 4 -> 5).
4. When half is flown, two vehicles leave: one loses its link for good (heartbeat lost), one
   has a battery failure and returns to launch (low battery); each leave replans (5 -> 3).
5. Wait for the mission to complete and print the summary from ``GET /missions/{id}``.

Everything is bounded by ``timeout_s``; a failure is one line on stderr and exit code 1.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from sim.errors import SwarmplanError

__all__ = ["run_demo", "report", "check_demo_args", "DemoError"]

log = logging.getLogger(__name__)


#: the states a mission ends in
ENDED = ("completed", "incomplete", "failed", "aborted", "interrupted")
#: bound of one HTTP request of the demo (s): the first plan of a fresh machine compiles the
#: model's kernels (about 15 s on 2 cores) before it answers
HTTP_TIMEOUT_S = 120.0


class DemoError(SwarmplanError):
    """The demo could not finish; the message says at which step and why."""


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _wait(what: str, pred: Any, *, deadline: float, period_s: float = 0.1) -> Any:
    while True:
        value = await pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise DemoError(f"demo: timed out waiting for {what}")
        await asyncio.sleep(period_s)


async def _demo(
    *, speedup: float, timeout_s: float, planner: str | None, progress: Any
) -> dict[str, Any]:
    import httpx
    import uvicorn

    from api.config import Settings
    from api.main import create_app, quiet_startup_errors

    t0 = time.monotonic()
    deadline = t0 + timeout_s
    key = secrets.token_urlsafe(18)
    with tempfile.TemporaryDirectory(prefix="swarmplan-demo-") as tmp:
        chosen: dict[str, Any] = {"planner": planner} if planner else {}
        settings = Settings(
            _env_file=None,
            host="127.0.0.1",
            port=_free_port(),
            database_url=f"sqlite:///{Path(tmp) / 'demo.db'}",
            api_keys=[key],
            mavlink_url="udpin://127.0.0.1:0",
            emulate=4,
            emulator_speedup=speedup,
            emulator_recharge_s=None,
            heartbeat_timeout_s=2.0,
            mission_timeout_s=timeout_s,
            **chosen,
        )
        app = create_app(settings)
        quiet_startup_errors()
        server = uvicorn.Server(
            uvicorn.Config(
                app, host=settings.host, port=settings.port, log_level="error", lifespan="on"
            )
        )
        serve = asyncio.create_task(server.serve(), name="demo-server")
        base = f"http://{settings.host}:{settings.port}"
        auth = {"Authorization": f"Bearer {key}"}
        try:
            # reads need the key too (issue 12 §6: private by default)
            async with httpx.AsyncClient(
                base_url=base, timeout=HTTP_TIMEOUT_S, headers=auth
            ) as http:

                async def up() -> bool:
                    if serve.done():
                        raise DemoError(
                            f"demo: the service stopped while starting: {serve.exception()!r}"
                        )
                    try:
                        return (await http.get("/health")).status_code == 200
                    except httpx.TransportError:
                        return False

                await _wait("the service to start", up, deadline=deadline)

                async def n_vehicles(n: int) -> Any:
                    r = (await http.get("/vehicles")).json()
                    return sum(1 for v in r["data"] if v["link_healthy"]) >= n

                await _wait(
                    "4 emulated vehicles on the link", lambda: n_vehicles(4), deadline=deadline
                )
                health = (await http.get("/health")).json()
                progress(
                    f"service up: planner {health['planner']}, {health['vehicles']} vehicles on {health['link']}"
                )
                r = await http.post("/missions", json={"name": "paper 4-5-3 demo"}, headers=auth)
                if r.status_code != 201:
                    raise DemoError(
                        f"demo: POST /missions answered {r.status_code}: {r.json().get('detail', r.text)}"
                    )
                mid = r.json()["id"]
                progress(f"mission {mid}: planned for 4 UAVs, uploading")
                control = app.state.control
                emulator = control.emulator

                async def mission() -> dict[str, Any]:
                    return (await http.get(f"/missions/{mid}")).json()

                async def check() -> dict[str, Any]:
                    m = await mission()
                    if m["state"] in ENDED:
                        raise DemoError(
                            f"demo: the mission ended before the swarm changes ({m['state']}: {m['reason']})"
                        )
                    return m

                async def visits(n: int) -> bool:
                    m = await check()
                    return m["state"] == "flying" and sum(u["visits"] for u in m["uavs"]) >= n

                def replanned_for(text: str) -> Any:
                    async def pred() -> bool:
                        m = await mission()
                        return any(
                            e["kind"] in ("replanned", "replan_declined") and text in e["reason"]
                            for e in m["events"]
                        )

                    return pred

                def busiest(m: dict[str, Any], exclude: set[int]) -> int:
                    cands = [
                        u for u in m["uavs"] if u["state"] == "flying" and u["sysid"] not in exclude
                    ]
                    if not cands:
                        raise DemoError(
                            "demo: no vehicle is still flying its mission; cannot make one leave"
                        )
                    return max(cands, key=lambda u: (u["plan_len"] - u["plan_index"], -u["sysid"]))[
                        "sysid"
                    ]

                await _wait(
                    "the first cells visited", lambda: visits(4), deadline=deadline, period_s=0.05
                )
                new = await asyncio.to_thread(emulator.add_vehicle)
                new_sysid = int(getattr(new, "sysid", new))
                progress(f"vehicle {new_sysid} joins the swarm (4 -> 5)")
                await _wait(
                    "the replan after the join",
                    replanned_for(f"vehicle {new_sysid} joined"),
                    deadline=deadline,
                    period_s=0.05,
                )
                try:
                    from sim.emulator import Fault
                except ImportError:
                    from sim.emulator.types import Fault

                n0 = sum(u["visits"] for u in (await check())["uavs"])
                await _wait(
                    "the new vehicle at work",
                    lambda: visits(n0 + 3),
                    deadline=deadline,
                    period_s=0.05,
                )
                lost = busiest(await check(), {new_sysid})
                await asyncio.to_thread(emulator.kill, lost)
                progress(f"vehicle {lost} loses its link (5 -> 4)")
                await _wait(
                    "the replan after the first leave",
                    replanned_for(f"vehicle {lost} left"),
                    deadline=deadline,
                    period_s=0.05,
                )
                n0 = sum(u["visits"] for u in (await check())["uavs"])
                await _wait(
                    "the swarm flying on without it",
                    lambda: visits(n0 + 2),
                    deadline=deadline,
                    period_s=0.05,
                )
                low = busiest(await check(), {new_sysid, lost})
                await asyncio.to_thread(emulator.inject, low, Fault.battery_failure(0.1))
                progress(f"vehicle {low} has a battery failure and returns to launch (4 -> 3)")
                await _wait(
                    "the replan after the second leave",
                    replanned_for(f"vehicle {low} left"),
                    deadline=deadline,
                    period_s=0.05,
                )

                async def ended() -> dict[str, Any] | None:
                    m = await mission()
                    return m if m["state"] in ENDED else None

                m = await _wait("the mission to complete", ended, deadline=deadline, period_s=0.1)
                plan_events = [e for e in m["events"] if e["kind"] == "replanned"]
                uploads_lat = [
                    e["data"].get("latency_s") for e in m["events"] if e["kind"] == "uploaded"
                ]
                return {
                    "mission_id": mid,
                    "state": m["state"],
                    "reason": m["reason"],
                    "planner": m["planner"],
                    "demand_satisfaction": round(m["demand_satisfaction"], 4),
                    "coverage": round(m["coverage"], 4),
                    "energy_j": round(m["energy_j"], 1),
                    "energy_strategic_j": round(m["energy_strategic_j"], 1),
                    "energy_non_strategic_j": round(m["energy_non_strategic_j"], 1),
                    "replans": m["replans"],
                    "replan_reasons": [e["reason"] for e in plan_events],
                    "declined_replans": [
                        e["reason"] for e in m["events"] if e["kind"] == "replan_declined"
                    ],
                    "replan_upload_latency_s": uploads_lat,
                    "uploads": m["uploads"],
                    "events": len(m["events"]),
                    "wall_s": round(time.monotonic() - t0, 2),
                }
        finally:
            server.should_exit = True
            try:
                await asyncio.wait_for(serve, 15.0)
            except (TimeoutError, asyncio.CancelledError):
                serve.cancel()
            except Exception as err:  # the summary (or the error) matters more than the shutdown
                log.warning("demo server shutdown: %r", err)


def check_demo_args(*, speedup: float, timeout_s: float, planner: str | None) -> None:
    """The flags of ``swarmplan demo`` in range, before anything starts: one line naming each
    bad flag and the fix (an unknown ``--planner`` used to fly greedy silently)."""
    import math

    problems = []
    if not (math.isfinite(speedup) and 0 < speedup <= 1000):
        problems.append(
            f"--speedup: {speedup:g} is outside (0, 1000]; simulated seconds per wall second"
        )
    if not (math.isfinite(timeout_s) and 0 < timeout_s <= 86_400):
        problems.append(
            f"--timeout-s: {timeout_s:g} is outside (0, 86400]; the demo's wall-time bound in seconds"
        )
    if planner is not None:
        from planner.base import planner_names

        names = planner_names()
        if planner not in names:
            problems.append(f"--planner: {planner!r} is unknown; choose one of {', '.join(names)}")
    if problems:
        from api.cli.preflight import SettingsError

        raise SettingsError(problems)  # printed one line per flag


def run_demo(
    *,
    as_json: bool,
    speedup: float = 10.0,
    timeout_s: float = 180.0,
    planner: str | None = None,
    verbose: bool = False,
) -> int:
    check_demo_args(speedup=speedup, timeout_s=timeout_s, planner=planner)

    def progress(text: str) -> None:
        if not as_json:
            print(f"[{time.strftime('%H:%M:%S')}] {text}", file=sys.stderr)

    quieted: dict[str, int] = {}  # the service's loggers, quiet while the demo runs, then restored
    if not logging.getLogger().isEnabledFor(logging.INFO):
        for name in ("uvicorn", "uvicorn.error", "api", "mavlink_bridge", "sim"):
            quieted[name] = logging.getLogger(name).level
            logging.getLogger(name).setLevel(logging.ERROR)
    try:
        out = asyncio.run(
            _demo(speedup=speedup, timeout_s=timeout_s, planner=planner, progress=progress)
        )
    except SwarmplanError:
        raise
    except Exception as err:  # the README's first command never shows a traceback
        log.debug("demo failed", exc_info=True)
        raise DemoError(f"demo: {type(err).__name__}: {err}") from None
    finally:
        for name, level in quieted.items():
            logging.getLogger(name).setLevel(level)
    return report(out, as_json=as_json)


def report(out: dict[str, Any], *, as_json: bool) -> int:
    """Print the demo's summary; the exit code: 0 when the mission completed, else 1 with one
    line on stderr that says how it ended and why."""
    if as_json:
        keys = (
            "mission_id",
            "state",
            "reason",
            "planner",
            "demand_satisfaction",
            "coverage",
            "energy_j",
            "replans",
            "declined_replans",
            "uploads",
            "events",
            "wall_s",
        )
        print(json.dumps({k: out[k] for k in keys}))
    else:
        print(
            f"mission {out['mission_id']} {out['state']} with planner {out['planner']} in {out['wall_s']} s"
        )
        print(
            f"  demand satisfaction {100 * out['demand_satisfaction']:.1f} %   coverage {100 * out['coverage']:.1f} %"
        )
        print(
            f"  energy {out['energy_j'] / 1000:.1f} kJ (strategic {out['energy_strategic_j'] / 1000:.1f} kJ, "
            f"other {out['energy_non_strategic_j'] / 1000:.1f} kJ)"
        )
        print(f"  replans {out['replans']}, uploads {out['uploads']}, events {out['events']}")
        for reason, lat in zip(out["replan_reasons"], out["replan_upload_latency_s"], strict=False):
            print(f"    replan: {reason} (new missions uploaded in {lat} s)")
        for reason in out.get("declined_replans", []):
            print(f"    kept the plan being flown: {reason}")
    if out["state"] != "completed":
        print(
            f"swarmplan: demo: the mission ended {out['state']}, not completed: {out['reason']}",
            file=sys.stderr,
        )
        return 1
    return 0
