"""``GET /health``: is the service up, which planner and link it uses. Anyone may ask whether
it is up (status, version, database, vehicle count: a load balancer's probe); the rest (planner,
link, active mission, home) needs a key when reads do.

The database is probed (``SELECT 1``) at most once per :data:`DB_PROBE_TTL_S`: a probe that
answers every poll of a busy load balancer would cost the service a session per request. A
failed probe is not kept: the next request probes again, so a recovery shows at once."""

from __future__ import annotations

import time
from functools import lru_cache
from typing import Literal

from fastapi import APIRouter, Request
from sqlalchemy import text
from sqlmodel import Session

from api.deps import bearer_of, key_is_valid
from api.routes.metrics import link_counters
from api.schemas import HealthPublic, LatLon

router = APIRouter(tags=["health"])

#: seconds a good database probe answers ``/health`` for
DB_PROBE_TTL_S = 0.5


def _database_ok(request: Request) -> bool:
    """``SELECT 1`` on the service's database, or a good answer under :data:`DB_PROBE_TTL_S` old."""
    state = request.app.state
    now = time.monotonic()
    if now - getattr(state, "db_probe_ok_at", -1e9) < DB_PROBE_TTL_S:
        return True
    try:
        with Session(state.engine) as session:
            session.exec(text("SELECT 1"))  # type: ignore[call-overload]
    except Exception:  # the answer is the health report, not a 500
        state.db_probe_ok_at = -1e9
        return False
    state.db_probe_ok_at = now
    return True


@lru_cache(maxsize=1)
def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("swarmplan")
    except PackageNotFoundError:
        return "0+unknown"


@router.get("/health", response_model=HealthPublic, operation_id="health")
async def health(request: Request) -> HealthPublic:
    from planner.base import planner_names

    control = request.app.state.control  # not a dependency: a load balancer polls this
    settings = control.settings
    full = settings.public_reads or key_is_valid(
        bearer_of(request.headers.get("authorization")), settings.api_keys
    )

    db_ok = _database_ok(request)
    run = control.active_run()
    emu = control.emulator
    vehicles = sum(1 for v in control.fleet.vehicles().values() if v.healthy)
    status: Literal["ok", "degraded"] = "ok" if db_ok else "degraded"
    if not full:
        return HealthPublic(status=status, version=_version(), database=db_ok, vehicles=vehicles)
    return HealthPublic(
        status=status,
        version=_version(),
        database=db_ok,
        planner=control.default_planner,
        planners=planner_names(),
        link=control.fleet.description,
        vehicles=vehicles,
        emulator=len(getattr(emu, "ports", []) or []) if emu is not None else 0,
        active_mission=run.mission_id if run else None,
        home=LatLon(lat=control.settings.home_lat, lon=control.settings.home_lon),
        link_counters=link_counters(control.fleet),
    )
