"""``GET /health``: is the service up, which planner and link it uses. Anyone may ask whether
it is up (status, version, database, vehicle count: a load balancer's probe); the rest (planner,
link, active mission, home) needs a key when reads do."""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

from fastapi import APIRouter, Request
from sqlalchemy import text

from api.deps import ControlDep, SessionDep, bearer_of, key_is_valid
from api.routes.metrics import link_counters
from api.schemas import HealthPublic, LatLon

router = APIRouter(tags=["health"])


@lru_cache(maxsize=1)
def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("swarmplan")
    except PackageNotFoundError:
        return "0+unknown"


@router.get("/health", response_model=HealthPublic, operation_id="health")
async def health(request: Request, session: SessionDep, control: ControlDep) -> HealthPublic:
    from planner.base import planner_names

    settings = control.settings
    full = settings.public_reads or key_is_valid(
        bearer_of(request.headers.get("authorization")), settings.api_keys
    )

    try:
        session.exec(text("SELECT 1"))  # type: ignore[call-overload]
        db_ok = True
    except Exception:  # the answer is the health report, not a 500
        db_ok = False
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
