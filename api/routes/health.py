"""``GET /health``: is the service up, which planner and link it uses."""

from __future__ import annotations

from functools import lru_cache

from fastapi import APIRouter
from sqlalchemy import text

from api.deps import ControlDep, SessionDep
from api.schemas import HealthPublic, LatLon

router = APIRouter(tags=["health"])


@lru_cache(maxsize=1)
def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("swarmplan")
    except PackageNotFoundError:
        return "0+unknown"


@router.get("/health", response_model=HealthPublic)
async def health(session: SessionDep, control: ControlDep) -> HealthPublic:
    from planner.base import planner_names

    try:
        session.exec(text("SELECT 1"))  # type: ignore[call-overload]
        db_ok = True
    except Exception:  # the answer is the health report, not a 500
        db_ok = False
    run = control.active_run()
    emu = control.emulator
    return HealthPublic(
        status="ok" if db_ok else "degraded",
        version=_version(),
        database=db_ok,
        planner=control.default_planner,
        planners=planner_names(),
        link=control.fleet.description,
        vehicles=sum(1 for v in control.fleet.vehicles().values() if v.healthy),
        emulator=len(getattr(emu, "ports", []) or []) if emu is not None else 0,
        active_mission=run.mission_id if run else None,
        home=LatLon(lat=control.settings.home_lat, lon=control.settings.home_lon),
    )
