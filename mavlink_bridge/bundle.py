"""A mission on a map and in the ground stations' files: GeoJSON, KML and a zip bundle.

Pure functions of the scenario (grid, area, strategic cells), its WGS84 origin and a plan (the
JSON of ``swarmplan plan --json``: ``uavs: [{"id": slot, "cells": [[row, col], ...]}, ...]``);
the geometry is :mod:`sim.geo`'s. :mod:`api.export` is their front for the service.

What each holds:

* **GeoJSON** (RFC 7946, ``[lon, lat]``): a FeatureCollection whose features carry
  ``properties.kind``: one ``area`` Polygon (the area polygon, or the grid's rectangle), one
  ``cell`` Polygon per cell (``row``, ``col``, ``index``, ``strategic``, ``demand``,
  ``in_area``), one ``strategic`` Point per strategic cell (``row``, ``col``, ``demand``) and
  one ``route`` LineString of cell centres per UAV (``slot``, ``sysid``, ``cells``; a route of
  one cell repeats its centre, since a LineString needs two positions).
* **KML** 2.2: the same in four folders (Area, Cells, Strategic cells, Routes), properties as
  ``ExtendedData``; routes at the flight altitude relative to the ground.
* **bundle** (zip): ``mission.geojson``, ``mission.kml``, ``plan.json`` and per UAV a
  QGroundControl ``qgc/uav-<sysid>.plan`` whose ``geoFence`` is the area and a Mission Planner
  ``mission-planner/uav-<sysid>.waypoints``, with ``manifest.json`` listing them. Entries carry
  a fixed date, so the same mission gives the same bytes.
"""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Mapping
from typing import Any

import numpy as np

from mavlink_bridge.formats import to_qgc_plan, to_waypoints
from mavlink_bridge.mission import Firmware, build_mission, plan_uav_cells, sysid_for_uav
from sim.config import Scenario
from sim.geo import (
    GeoOrigin,
    area_ring_lonlat,
    cell_center_wgs84,
    cell_centers_wgs84,
    cell_corners_wgs84,
    cells_in_area,
    scenario_origin,
)

__all__ = [
    "OriginLike",
    "resolve_origin",
    "plan_geojson",
    "plan_kml",
    "mission_bundle",
    "GEOJSON_MEDIA_TYPE",
    "KML_MEDIA_TYPE",
    "ZIP_MEDIA_TYPE",
]

GEOJSON_MEDIA_TYPE = "application/geo+json"
KML_MEDIA_TYPE = "application/vnd.google-earth.kml+xml"
ZIP_MEDIA_TYPE = "application/zip"

#: a GeoOrigin, a (lat, lon[, alt_amsl_m]) tuple, or None for the scenario's own origin
OriginLike = GeoOrigin | tuple[float, float] | tuple[float, float, float] | None

_KML_NS = "http://www.opengis.net/kml/2.2"


def resolve_origin(scenario: Scenario, origin: OriginLike = None) -> GeoOrigin:
    """``origin`` as a :class:`~sim.geo.GeoOrigin`; ``None``: the scenario's (or the default)."""
    if origin is None:
        return scenario_origin(scenario)
    if isinstance(origin, GeoOrigin):
        return origin
    return GeoOrigin(*(float(v) for v in origin))


def _demand(scenario: Scenario) -> dict[tuple[int, int], int]:
    return {(int(s.cell[0]), int(s.cell[1])): int(s.demand) for s in scenario.strategic}


def _routes(
    scenario: Scenario, plan: Mapping[str, Any] | None, roster: Mapping[int, int] | None
) -> list[tuple[int, int, list[tuple[int, int]]]]:
    """(slot, sysid, cells) per UAV of the plan, by sysid; without a roster sysid = slot + 1."""
    if plan is None:
        return []
    tracks = plan_uav_cells(plan, scenario=scenario)
    by_slot = {int(slot): int(sysid) for sysid, slot in (roster or {}).items()}
    out = []
    for slot, cells in tracks.items():
        if roster is not None and slot not in by_slot:
            continue  # a plan slot no vehicle flies
        out.append(
            (slot, by_slot.get(slot, sysid_for_uav(slot)), [(int(r), int(c)) for r, c in cells])
        )
    return sorted(out, key=lambda t: t[1])


def _route_lonlat(
    cells: list[tuple[int, int]], *, origin: GeoOrigin, scenario: Scenario
) -> list[list[float]]:
    arr = np.asarray(cells, dtype=float).reshape(-1, 2)
    lat, lon = cell_center_wgs84(arr[:, 0], arr[:, 1], origin=origin, scenario=scenario)
    pts = [
        [float(a), float(b)] for a, b in zip(np.atleast_1d(lon), np.atleast_1d(lat), strict=True)
    ]
    return pts if len(pts) >= 2 else pts * 2


def plan_geojson(
    scenario: Scenario,
    *,
    origin: OriginLike = None,
    plan: Mapping[str, Any] | None = None,
    roster: Mapping[int, int] | None = None,
    name: str = "",
) -> dict[str, Any]:
    """The mission as a GeoJSON FeatureCollection (a JSON-ready dict; see the module docstring).

    :param scenario: grid, area (and its polygon) and strategic cells.
    :param origin: WGS84 SW corner; default the scenario's ``area.origin`` or the default origin.
    :param plan: the planner's plan JSON (``uavs[].id``, ``uavs[].cells``); ``None``: no routes.
    :param roster: sysid -> plan slot of the vehicles that fly it; ``None``: every plan UAV,
        sysid = slot + 1.
    :param name: the mission's name, in the collection's ``properties``.
    """
    o = resolve_origin(scenario, origin)
    rows, cols = scenario.grid.rows, scenario.grid.cols
    demand = _demand(scenario)
    inside = cells_in_area(scenario)
    corners = cell_corners_wgs84(scenario, o)
    centres = cell_centers_wgs84(scenario, o)
    feats: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "geometry": {"type": "Polygon", "coordinates": [area_ring_lonlat(scenario, o)]},
            "properties": {
                "kind": "area",
                "source": "polygon" if scenario.area.polygon is not None else "grid",
                "width_m": scenario.area.width_m,
                "height_m": scenario.area.height_m,
                "rows": rows,
                "cols": cols,
            },
        }
    ]
    for k in range(rows * cols):
        r, c = divmod(k, cols)
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "Polygon", "coordinates": [corners[k].tolist()]},
                "properties": {
                    "kind": "cell",
                    "row": r,
                    "col": c,
                    "index": k,
                    "strategic": (r, c) in demand,
                    "demand": demand.get((r, c), 0),
                    "in_area": bool(inside[k]),
                },
            }
        )
    for (r, c), d in demand.items():
        feats.append(
            {
                "type": "Feature",
                "geometry": {"type": "Point", "coordinates": centres[r * cols + c].tolist()},
                "properties": {"kind": "strategic", "row": r, "col": c, "demand": d},
            }
        )
    for slot, sysid, cells in _routes(scenario, plan, roster):
        feats.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": _route_lonlat(cells, origin=o, scenario=scenario),
                },
                "properties": {
                    "kind": "route",
                    "slot": slot,
                    "sysid": sysid,
                    "cells": [list(c) for c in cells],
                    "altitude_m": scenario.uav.altitude_m,
                },
            }
        )
    return {
        "type": "FeatureCollection",
        "properties": {
            "name": name,
            "origin": {"lat": o.lat_deg, "lon": o.lon_deg, "alt_amsl_m": o.alt_amsl_m},
        },
        "features": feats,
    }


# ---- KML -------------------------------------------------------------------------------------


def _coords(points: list[list[float]], alt_m: float | None = None) -> str:
    if alt_m is None:
        return " ".join(f"{lon!r},{lat!r}" for lon, lat in points)
    return " ".join(f"{lon!r},{lat!r},{alt_m!r}" for lon, lat in points)


def _sub(parent: ET.Element, tag: str, text: str | None = None, **attrs: str) -> ET.Element:
    el = ET.SubElement(parent, f"{{{_KML_NS}}}{tag}", attrs)
    if text is not None:
        el.text = text
    return el


def _placemark(folder: ET.Element, name: str, props: Mapping[str, Any], style: str) -> ET.Element:
    pm = _sub(folder, "Placemark")
    _sub(pm, "name", name)
    _sub(pm, "styleUrl", f"#{style}")
    ext = _sub(pm, "ExtendedData")
    for key, value in props.items():
        d = _sub(ext, "Data", name=str(key))
        _sub(
            d,
            "value",
            json.dumps(value)
            if isinstance(value, list | dict)
            else str(value).lower()
            if isinstance(value, bool)
            else str(value),
        )
    return pm


def _polygon(pm: ET.Element, ring: list[list[float]]) -> None:
    poly = _sub(pm, "Polygon")
    outer = _sub(poly, "outerBoundaryIs")
    lr = _sub(outer, "LinearRing")
    _sub(lr, "coordinates", _coords(ring))


def plan_kml(
    scenario: Scenario,
    *,
    origin: OriginLike = None,
    plan: Mapping[str, Any] | None = None,
    roster: Mapping[int, int] | None = None,
    name: str = "",
) -> str:
    """The mission as a KML 2.2 document (text, UTF-8 XML); arguments as :func:`plan_geojson`,
    whose features it holds in four folders (see the module docstring)."""
    gj = plan_geojson(scenario, origin=origin, plan=plan, roster=roster, name=name)
    ET.register_namespace("", _KML_NS)
    root = ET.Element(f"{{{_KML_NS}}}kml")
    doc = _sub(root, "Document")
    _sub(doc, "name", name or "swarmplan mission")
    for sid, line, fill in (
        ("area", "ff00a5ff", "2000a5ff"),
        ("cell", "80ffffff", "00ffffff"),
        ("outside", "40ffffff", "600000ff"),
        ("strategic", "ff0000ff", "800000ff"),
        ("route", "ffff7f00", "00000000"),
    ):
        st = _sub(doc, "Style", id=sid)
        ls = _sub(st, "LineStyle")
        _sub(ls, "color", line)
        _sub(ls, "width", "3" if sid == "route" else "1")
        ps = _sub(st, "PolyStyle")
        _sub(ps, "color", fill)
    folders = {k: _sub(doc, "Folder") for k in ("area", "cell", "strategic", "route")}
    for k, title in (
        ("area", "Area"),
        ("cell", "Cells"),
        ("strategic", "Strategic cells"),
        ("route", "Routes"),
    ):
        _sub(folders[k], "name", title)
    for f in gj["features"]:
        p = f["properties"]
        kind = p["kind"]
        g = f["geometry"]
        if kind == "area":
            pm = _placemark(folders[kind], "area", p, "area")
            _polygon(pm, g["coordinates"][0])
        elif kind == "cell":
            style = "strategic" if p["strategic"] else ("cell" if p["in_area"] else "outside")
            pm = _placemark(folders[kind], f"cell {p['row']},{p['col']}", p, style)
            _polygon(pm, g["coordinates"][0])
        elif kind == "strategic":
            pm = _placemark(
                folders[kind],
                f"strategic {p['row']},{p['col']} (demand {p['demand']})",
                p,
                "strategic",
            )
            pt = _sub(pm, "Point")
            _sub(pt, "coordinates", _coords([g["coordinates"]]))
        else:
            pm = _placemark(folders[kind], f"UAV {p['sysid']} (slot {p['slot']})", p, "route")
            ls = _sub(pm, "LineString")
            _sub(ls, "tessellate", "1")
            _sub(ls, "altitudeMode", "relativeToGround")
            _sub(ls, "coordinates", _coords(g["coordinates"], alt_m=float(p["altitude_m"])))
    ET.indent(root)
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="unicode") + "\n"


# ---- the bundle ------------------------------------------------------------------------------


def mission_bundle(
    scenario: Scenario,
    *,
    plan: Mapping[str, Any],
    origin: OriginLike = None,
    roster: Mapping[int, int] | None = None,
    firmware: Firmware | str = Firmware.PX4,
    name: str = "",
) -> bytes:
    """The mission as a zip (bytes; see the module docstring for its entries).

    :param plan: the planner's plan JSON; every UAV of ``roster`` (or of the plan) gets a
        ``.plan`` and a ``.waypoints``.
    :param firmware: ``px4`` or ``ardupilot`` mission conventions (ArduPilot: seq 0 is home).
    Other arguments as :func:`plan_geojson`. Raises :class:`~mavlink_bridge.errors.PlanJsonError`
    for a plan that does not fit the scenario.
    """
    o = resolve_origin(scenario, origin)
    fw = Firmware.parse(firmware)
    ring = area_ring_lonlat(scenario, o)
    fence = [[(lat, lon) for lon, lat in ring]]
    from sim.model import SystemModel

    d_data = SystemModel.from_scenario(scenario).cell_data_s
    entries: list[tuple[str, bytes]] = []
    files = []
    for slot, sysid, _cells in _routes(scenario, plan, roster):
        items = build_mission(
            plan, slot, origin=o, scenario=scenario, firmware=fw, cell_data_s=d_data
        )
        doc = to_qgc_plan(
            items,
            firmware=fw,
            cruise_speed_m_s=scenario.uav.speed_m_s,
            home_alt_amsl_m=o.alt_amsl_m,
            geofence=fence,
        )
        p_name, w_name = f"qgc/uav-{sysid}.plan", f"mission-planner/uav-{sysid}.waypoints"
        entries.append((p_name, (json.dumps(doc, indent=4, allow_nan=False) + "\n").encode()))
        entries.append(
            (w_name, to_waypoints(items, firmware=fw, home_alt_amsl_m=o.alt_amsl_m).encode())
        )
        files.append(
            {"sysid": sysid, "slot": slot, "plan": p_name, "waypoints": w_name, "items": len(items)}
        )
    gj = plan_geojson(scenario, origin=o, plan=plan, roster=roster, name=name)
    entries.append(("mission.geojson", (json.dumps(gj, indent=1) + "\n").encode()))
    entries.append(
        ("mission.kml", plan_kml(scenario, origin=o, plan=plan, roster=roster, name=name).encode())
    )
    entries.append(("plan.json", (json.dumps(dict(plan), indent=1, default=str) + "\n").encode()))
    manifest = {
        "name": name,
        "firmware": fw.value,
        "origin": {"lat": o.lat_deg, "lon": o.lon_deg, "alt_amsl_m": o.alt_amsl_m},
        "grid": [scenario.grid.rows, scenario.grid.cols],
        "uavs": files,
        "files": ["manifest.json"] + [n for n, _ in entries],
    }
    entries.insert(0, ("manifest.json", (json.dumps(manifest, indent=1) + "\n").encode()))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for entry_name, data in entries:
            info = zipfile.ZipInfo(entry_name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, data)
    return buf.getvalue()
