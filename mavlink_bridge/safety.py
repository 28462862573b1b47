"""Safety before upload: a mission stays inside its area's fence and near its vehicle's home,
and the fence itself goes to the vehicle as a ``MAV_MISSION_TYPE_FENCE`` mission.

:func:`mission_safety_problems` checks every positioned item of a mission (waypoints, takeoff,
land; not home, not RTL) against

* the **fence**: the area's outline (``area.polygon``, or the grid's rectangle) grown by
  ``margin_m`` (default :data:`DEFAULT_FENCE_MARGIN_M`), in local metres around the area's
  origin (:mod:`sim.geo`, one geometry for the whole product);
* the **distance from home**: at most ``max_distance_from_home_m`` (default
  :data:`DEFAULT_MAX_DISTANCE_FROM_HOME_M`, 5 km) from the vehicle's home, on the WGS84
  ellipsoid -- this catches a mission built for another place (a wrong or missing ``--origin``)
  before a vehicle flies 4,000 km toward it.

Each problem names the item (seq), where it is, the limit and the fix;
:func:`check_mission_safety` raises :class:`~mavlink_bridge.errors.UnsafeMissionError` with all
of them. :func:`fence_items` turns the fence into inclusion-polygon vertices
(``MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION``, 5001, ``param1`` = the vertex count), which
PX4 and ArduPilot both accept as a fence upload (``MISSION_COUNT`` with mission_type 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from mavlink_bridge.errors import UnsafeMissionError
from sim.config import Scenario
from sim.geo import (
    GeoOrigin,
    area_ring_lonlat,
    geodesic_distance_m,
    scenario_origin,
    wgs84_to_local,
)
from sim.mavlink_enums import MavCmd, MavFrame, MissionType
from sim.mission_item import MissionItem

__all__ = [
    "DEFAULT_FENCE_MARGIN_M",
    "DEFAULT_MAX_DISTANCE_FROM_HOME_M",
    "NAV_FENCE_POLYGON_VERTEX_INCLUSION",
    "fence_items",
    "mission_safety_problems",
    "check_mission_safety",
]

#: how far outside the area's outline an item may lie (m): a waypoint sits at a cell centre,
#: so a few tens of metres cover a GPS error and a copter's overshoot at the fence
DEFAULT_FENCE_MARGIN_M = 50.0
#: the farthest an item may be from the vehicle's home (m)
DEFAULT_MAX_DISTANCE_FROM_HOME_M = 5_000.0
#: MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
NAV_FENCE_POLYGON_VERTEX_INCLUSION = 5001

#: items whose position is flown to (home at ArduPilot's seq 0 is the vehicle's own position)
_FLOWN = frozenset(
    {
        MavCmd.NAV_WAYPOINT,
        MavCmd.NAV_TAKEOFF,
        MavCmd.NAV_LAND,
        MavCmd.NAV_LOITER_TIME,
        MavCmd.NAV_LOITER_UNLIM,
        MavCmd.NAV_LOITER_TURNS,
    }
)


def fence_items(ring_lonlat: Sequence[Sequence[float]]) -> list[MissionItem]:
    """The inclusion polygon of ``ring_lonlat`` as fence items (seq 0..n-1, the closing vertex
    dropped, frame GLOBAL, ``param1`` = n); ``ValueError`` for fewer than 3 vertices."""
    pts = [(float(lon), float(lat)) for lon, lat in ring_lonlat]
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts = pts[:-1]
    if len(pts) < 3:
        raise ValueError(f"fence: {len(pts)} vertices; an inclusion polygon needs at least 3")
    n = len(pts)
    return [
        MissionItem(
            seq=k,
            command=NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            frame=MavFrame.GLOBAL,
            param1=float(n),
            x=int(round(lat * 1e7)),
            y=int(round(lon * 1e7)),
            z=0.0,
            current=0,
            mission_type=MissionType.FENCE,
        )
        for k, (lon, lat) in enumerate(pts)
    ]


def mission_safety_problems(
    items: Sequence[MissionItem],
    *,
    scenario: Scenario,
    home_lat_lon: tuple[float, float] | None,
    origin: GeoOrigin | None = None,
    margin_m: float = DEFAULT_FENCE_MARGIN_M,
    max_distance_from_home_m: float = DEFAULT_MAX_DISTANCE_FROM_HOME_M,
) -> list[str]:
    """One line per item outside the fence (plus ``margin_m``) or farther than
    ``max_distance_from_home_m`` from ``home_lat_lon`` (``None``: the home is not known yet and
    only the fence is checked). Empty: safe to upload."""
    if not margin_m >= 0 or not max_distance_from_home_m > 0:
        raise ValueError(
            f"margin_m {margin_m} must be >= 0 and max_distance_from_home_m "
            f"{max_distance_from_home_m} > 0"
        )
    o = origin if origin is not None else scenario_origin(scenario)
    flown = [
        it
        for it in items
        if it.command in _FLOWN
        and it.mission_type == MissionType.MISSION
        and not (it.seq == 0 and it.command == MavCmd.NAV_WAYPOINT and it.frame == MavFrame.GLOBAL)
    ]
    if not flown:
        return []
    lat = np.array([it.x / 1e7 for it in flown])
    lon = np.array([it.y / 1e7 for it in flown])
    ring = np.asarray(area_ring_lonlat(scenario, o), dtype=float)
    rx, ry = wgs84_to_local(ring[:, 1], ring[:, 0], origin=o)
    fence = shapely.Polygon(np.stack([rx, ry], axis=1)).buffer(margin_m)
    x, y = wgs84_to_local(lat, lon, origin=o)
    inside = shapely.contains_xy(fence, x, y) | shapely.intersects_xy(fence.boundary, x, y)
    out: list[str] = []
    for k, it in enumerate(flown):
        if not inside[k]:
            far = not (np.isfinite(x[k]) and np.isfinite(y[k]))
            gap = (
                np.inf
                if far
                else float(shapely.distance(fence, shapely.Point(float(x[k]), float(y[k]))))
            )
            where = "far" if not np.isfinite(gap) else f"{gap + margin_m:.0f} m"
            out.append(
                f"item {it.seq}: ({lat[k]:.6f}, {lon[k]:.6f}) is {where} outside the area's fence "
                f"(margin {margin_m:g} m); build the mission for this area (its --origin) or widen the area"
            )
    if home_lat_lon is not None:
        d = geodesic_distance_m(
            np.full(len(flown), home_lat_lon[0]), np.full(len(flown), home_lat_lon[1]), lat, lon
        )
        for k, it in enumerate(flown):
            if d[k] > max_distance_from_home_m:
                out.append(
                    f"item {it.seq}: ({lat[k]:.6f}, {lon[k]:.6f}) is {d[k] / 1000:.1f} km from the "
                    f"vehicle's home ({home_lat_lon[0]:.6f}, {home_lat_lon[1]:.6f}), more than "
                    f"max_distance_from_home_m {max_distance_from_home_m:g}; check the mission's "
                    "origin against where the vehicle is"
                )
    return out


def check_mission_safety(
    items: Sequence[MissionItem],
    *,
    scenario: Scenario,
    home_lat_lon: tuple[float, float] | None,
    origin: GeoOrigin | None = None,
    margin_m: float = DEFAULT_FENCE_MARGIN_M,
    max_distance_from_home_m: float = DEFAULT_MAX_DISTANCE_FROM_HOME_M,
    sysid: int | None = None,
) -> None:
    """Raise :class:`UnsafeMissionError` listing every problem of
    :func:`mission_safety_problems` (``item`` = the first unsafe seq)."""
    problems = mission_safety_problems(
        items,
        scenario=scenario,
        home_lat_lon=home_lat_lon,
        origin=origin,
        margin_m=margin_m,
        max_distance_from_home_m=max_distance_from_home_m,
    )
    if problems:
        first = int(problems[0].split(":", 1)[0].split()[1])
        raise UnsafeMissionError(problems, sysid=sysid, item=first)
