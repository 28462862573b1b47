"""``POST /missions/preview``: plan a mission without storing or flying it, and answer the
routes as GeoJSON with the planner's predicted energy, demand satisfaction and coverage.

The body is the one of ``POST /missions`` (``start`` is ignored), validated and bounded by the
same schema; the planning goes through :meth:`api.control.ControlCenter.preview` (the same
planner cache as the missions), one preview at a time.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter
from pydantic import BaseModel, Field

from api.control import Preview
from api.deps import ApiKeyDep, ControlDep
from api.problems import PROBLEM_RESPONSES
from api.schemas import MissionCreate

__all__ = ["router", "preview_geojson", "PreviewPublic"]

router = APIRouter(prefix="/missions", tags=["missions"], responses=PROBLEM_RESPONSES)


class PreviewPublic(BaseModel):
    """A plan that was not stored: what ``POST /missions`` with the same body would fly."""

    planner: str
    grid: tuple[int, int]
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
        description="FeatureCollection: the area (kind=area), every cell (kind=cell, with row, "
        "col, strategic, demand, no_fly) and each UAV's route (kind=route, with sysid, slot)"
    )


def _to_lonlat(x: Any, y: Any, origin: tuple[float, float]) -> np.ndarray:
    from mavlink_bridge.geodesy import GeoOrigin, local_to_wgs84

    lat, lon = local_to_wgs84(np.asarray(x, float), np.asarray(y, float), origin=GeoOrigin(*origin))
    return np.stack([np.asarray(lon, float), np.asarray(lat, float)], axis=-1)


def _no_fly(scenario: Any) -> np.ndarray:
    """Cells outside the area polygon, where the scenario has one (sim.geo), else none."""
    n = scenario.grid.rows * scenario.grid.cols
    try:
        from sim.geo import cells_in_area

        return ~np.asarray(cells_in_area(scenario), dtype=bool).reshape(n)
    except Exception:  # no polygon support in this scenario: every cell flies
        return np.zeros(n, dtype=bool)


def preview_geojson(
    *,
    scenario: Any,
    origin: tuple[float, float],
    plan: dict[str, Any],
    roster: dict[int, int],
    polygon: list[list[float]] | None = None,
) -> dict[str, Any]:
    """The area, the cells and the routes of a plan as one GeoJSON FeatureCollection
    (``[lon, lat]`` positions). ``polygon`` is the area's outer ring when it has one."""
    rows, cols = scenario.grid.rows, scenario.grid.cols
    ch, cw = scenario.cell_size_m
    w, h = scenario.area.width_m, scenario.area.height_m
    features: list[dict[str, Any]] = []
    ring = polygon
    if ring is None:
        poly = getattr(scenario.area, "polygon", None)
        ring = [list(map(float, p)) for p in poly] if poly else None
    if ring is None:
        ring = _to_lonlat([0, w, w, 0, 0], [0, 0, h, h, 0], origin).tolist()
    elif ring[0] != ring[-1]:
        ring = [*ring, ring[0]]
    features.append({"type": "Feature", "properties": {"kind": "area"},
                     "geometry": {"type": "Polygon", "coordinates": [ring]}})
    demand = {tuple(s.cell): int(s.demand) for s in scenario.strategic}
    no_fly = _no_fly(scenario)
    r, c = np.divmod(np.arange(rows * cols), cols)
    x0, y0 = c * cw, (rows - r - 1) * ch
    xs = np.stack([x0, x0 + cw, x0 + cw, x0, x0], axis=1)
    ys = np.stack([y0, y0, y0 + ch, y0 + ch, y0], axis=1)
    corners = np.round(_to_lonlat(xs, ys, origin), 8)
    for k in range(rows * cols):
        rc = (int(r[k]), int(c[k]))
        features.append({
            "type": "Feature",
            "properties": {"kind": "cell", "row": rc[0], "col": rc[1], "strategic": rc in demand,
                           "demand": demand.get(rc, 0), "no_fly": bool(no_fly[k])},
            "geometry": {"type": "Polygon", "coordinates": [corners[k].tolist()]},
        })
    by_slot = {int(u["id"]): u["cells"] for u in plan.get("uavs", [])}
    for sysid, slot in sorted(roster.items()):
        cells = [tuple(p) for p in by_slot.get(slot, [])]
        path = [p for j, p in enumerate(cells) if j == 0 or p != cells[j - 1]]
        if not path:
            continue
        pr = np.array([p[0] for p in path], float)
        pc = np.array([p[1] for p in path], float)
        pts = np.round(_to_lonlat((pc + 0.5) * cw, (rows - pr - 0.5) * ch, origin), 8).tolist()
        geom = ({"type": "LineString", "coordinates": pts} if len(pts) > 1
                else {"type": "Point", "coordinates": pts[0]})
        features.append({"type": "Feature", "geometry": geom,
                         "properties": {"kind": "route", "sysid": sysid, "slot": slot,
                                        "cells": [list(p) for p in path]}})
    return {"type": "FeatureCollection", "features": features}


def _public(p: Preview, body: MissionCreate) -> PreviewPublic:
    polygon = None
    if body.area is not None and body.area.polygon is not None:
        polygon = [list(map(float, q)) for q in body.area.polygon.coordinates[0]]
    pred = {k: float(v) for k, v in (p.plan.get("predicted") or {}).items()}
    sc = p.scenario
    return PreviewPublic(
        planner=p.planner,
        grid=(sc.grid.rows, sc.grid.cols),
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
        geojson=preview_geojson(scenario=sc, origin=p.origin, plan=p.plan, roster=p.roster,
                                polygon=polygon),
    )


@router.post("/preview", response_model=PreviewPublic, responses={429: {"description": "a preview is planning"}})
async def preview_mission(body: MissionCreate, control: ControlDep, _key: ApiKeyDep) -> PreviewPublic:
    """Plan the mission of this body (as ``POST /missions`` would; ``start`` is ignored) and
    answer its routes and predicted figures; nothing is stored, nothing flies."""
    p = await control.preview(body)
    return _public(p, body)
