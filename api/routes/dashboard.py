"""``GET /``: the dashboard (static HTML and JavaScript, no build step; Leaflet is vendored in
``api/static/vendor/leaflet``), and ``GET /dashboard/config``: what the page needs to know of
the service (map tiles, home, planners)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field

from api.deps import ControlDep, SettingsDep

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"

router = APIRouter(include_in_schema=False)
config_router = APIRouter(prefix="/dashboard", tags=["dashboard"])


class DashboardConfig(BaseModel):
    tiles_url: str | None = Field(
        description="XYZ tile template from SWARMPLAN_TILES_URL; null: no tiles (offline)"
    )
    home: dict[str, float] = Field(description="the default area origin {lat, lon}")
    planner: str = Field(description="the default planner")
    planners: list[str]
    firmware: str


@router.get("/")
def dashboard() -> FileResponse:
    return FileResponse(STATIC_DIR / "index.html", media_type="text/html")


@config_router.get("/config", response_model=DashboardConfig)
async def dashboard_config(settings: SettingsDep, control: ControlDep) -> DashboardConfig:
    from planner.base import planner_names

    return DashboardConfig(
        tiles_url=settings.tiles_url,
        home={"lat": settings.home_lat, "lon": settings.home_lon},
        planner=control.default_planner,
        planners=planner_names(),
        firmware=settings.firmware.value,
    )
