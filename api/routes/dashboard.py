"""``GET /``: the dashboard (static HTML and JavaScript, no build step; Leaflet is vendored in
``api/static/vendor/leaflet``), ``GET /dashboard/config``: what the page needs to know of
the service (map tiles, home, planners; a read: it needs the key unless public reads), and
``GET /docs``: swagger-ui, vendored in ``api/static/vendor/swagger_ui`` (no CDN)."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field

from api.deps import ControlDep, ReadKeyDep, SettingsDep
from api.problems import PROBLEM_RESPONSES

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"

router = APIRouter(include_in_schema=False)
config_router = APIRouter(prefix="/dashboard", tags=["dashboard"], responses=PROBLEM_RESPONSES)
docs_router = APIRouter(include_in_schema=False)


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
async def dashboard_config(
    settings: SettingsDep, control: ControlDep, _key: ReadKeyDep
) -> DashboardConfig:
    from planner.base import planner_names

    return DashboardConfig(
        tiles_url=settings.tiles_url,
        home={"lat": settings.home_lat, "lon": settings.home_lon},
        planner=control.default_planner,
        planners=planner_names(),
        firmware=settings.firmware.value,
    )


@docs_router.get("/docs")
def docs() -> FileResponse:
    """The OpenAPI document in swagger-ui, from the service's own copy."""
    return FileResponse(STATIC_DIR / "docs.html", media_type="text/html")
