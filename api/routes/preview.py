"""``POST /missions/preview``: plan a mission without storing or flying it, and answer the
routes as GeoJSON with the planner's predicted energy, demand satisfaction and coverage.

The body is the one of ``POST /missions`` (``start`` is ignored), validated and bounded by the
same schema; the planning goes through :meth:`api.mission.control.ControlCenter.preview` (the same
planner cache as the missions), one preview at a time.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from pydantic import BaseModel, Field

from api.deps import ApiKeyDep, ControlDep, SettingsDep
from api.limits import check_plan_size, is_planning_error, planned_uavs, planning_problem
from api.mission.control import Preview
from api.problems import PROBLEM_RESPONSES, problem_doc
from api.schemas import MissionCreate
from sim.errors import SwarmplanError

__all__ = ["router", "preview_geojson", "PreviewPublic"]

router = APIRouter(prefix="/missions", tags=["missions"], responses=PROBLEM_RESPONSES)


class PreviewPublic(BaseModel):
    """A plan that was not stored: what ``POST /missions`` with the same body would fly."""

    planner: str
    grid: list[int] = Field(min_length=2, max_length=2, description="[rows, cols]")
    origin: dict[str, float] = Field(description="south-west corner of the grid {lat, lon}")
    width_m: float
    height_m: float
    vehicles: list[int] = Field(description="the sysids planned for (slot order)")
    on_link: list[int] = Field(description="those of them on the link now")
    energy_j: float = Field(description="predicted energy of the plan (J)")
    demand_satisfaction: float = Field(description="predicted share of the strategic demand served")
    coverage: float = Field(description="predicted share of the cells visited")
    predicted: dict[str, float] = Field(description="every figure the planner predicts")
    decision_ms: float
    plan_s: float = Field(description="wall time of the planning (s)")
    plan: dict[str, Any] = Field(description="the planner's plan (cells per slot)")
    geojson: dict[str, Any] = Field(
        description="FeatureCollection as GET /missions/{id}/export?format=geojson: the area "
        "(kind=area), every cell (kind=cell: row, col, strategic, demand, in_area), the strategic "
        "cells (kind=strategic) and each UAV's route (kind=route: sysid, slot, cells)"
    )


def preview_geojson(
    *, scenario: Any, origin: tuple[float, float], plan: dict[str, Any], roster: dict[int, int]
) -> dict[str, Any]:
    """The area, the cells, the strategic cells and the routes of a plan as one GeoJSON
    FeatureCollection: :func:`api.export.plan_geojson`, the same as the mission's export."""
    from api.export import plan_geojson

    return plan_geojson(scenario, origin=origin, plan=plan, roster=roster, name="preview")


def _public(p: Preview, body: MissionCreate) -> PreviewPublic:
    pred = {k: float(v) for k, v in (p.plan.get("predicted") or {}).items()}
    sc = p.scenario
    return PreviewPublic(
        planner=p.planner,
        grid=[sc.grid.rows, sc.grid.cols],
        origin={"lat": p.origin[0], "lon": p.origin[1]},
        width_m=sc.area.width_m,
        height_m=sc.area.height_m,
        vehicles=[s for s, _ in sorted(p.roster.items(), key=lambda kv: kv[1])],
        on_link=p.on_link,
        energy_j=pred.get("energy_j", 0.0),
        demand_satisfaction=pred.get("demand_satisfaction", 0.0),
        coverage=pred.get("coverage", 0.0),
        predicted=pred,
        decision_ms=float(p.plan.get("decision_ms", 0.0)),
        plan_s=round(p.plan_s, 4),
        plan=p.plan,
        geojson=preview_geojson(scenario=sc, origin=p.origin, plan=p.plan, roster=p.roster),
    )


@router.post(
    "/preview",
    response_model=PreviewPublic,
    operation_id="preview_mission",
    responses={429: problem_doc(429, "a preview is planning; retry after Retry-After")},
)
async def preview_mission(
    body: MissionCreate, control: ControlDep, settings: SettingsDep, _key: ApiKeyDep
) -> PreviewPublic:
    """Plan the mission of this body (as ``POST /missions`` would; ``start`` is ignored) and
    answer its routes and predicted figures; nothing is stored, nothing flies. Larger than
    ``SWARMPLAN_MAX_PLAN_SIZE`` cells x slots x UAVs: a 422 before any planning."""
    on_link = sum(1 for v in control.fleet.vehicles().values() if v.healthy)
    check_plan_size(body, uavs=planned_uavs(body, on_link=on_link), settings=settings)
    try:
        p = await control.preview(body)
    except SwarmplanError as err:
        if not is_planning_error(err):
            raise
        raise planning_problem(err, planner=body.planner) from None
    return _public(p, body)
