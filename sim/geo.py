"""The one geometry of swarmplan: grid cells <-> local metres <-> WGS84, and the area polygon.

Every package goes through this module: the model and the environments (cells and metres), the
MAVLink emulator (its vehicles' positions, :mod:`sim.emulator.kinematics`), the bridge
(:mod:`mavlink_bridge.geodesy` re-exports it) and the service (telemetry -> cells, exports).

**Frames.**

* *Grid*: ``row`` 0 is the north edge, ``col`` 0 the west edge; a cell's flat index is
  ``row * cols + col`` (row-major).
* *Local*: ``x`` east, ``y`` north, metres, origin at the area's **south-west corner**; cell
  ``(row, col)`` has its centre at ``((col + 0.5) w, (rows - row - 0.5) h)`` for cells ``h`` m
  high and ``w`` m wide. The local frame is the grid's own: ``x`` runs along its rows (col 0 to
  the last col), ``y`` from its south edge to row 0. With ``area.heading_deg`` 0 that is true
  east and north; with a heading ``θ`` the grid is turned ``θ`` clockwise about its south-west
  corner: ``y`` points at bearing ``θ`` and ``x`` at ``θ + 90``. Every planner and the model
  see only the grid; the heading lives in the local <-> WGS84 step (:class:`GeoOrigin`'s
  ``heading_deg``), so cells, routes, fences and exports turn together.
* *WGS84*: latitude and longitude in degrees (EPSG:4326). GeoJSON and KML order is
  ``[lon, lat]``; the functions here take and return ``lat`` and ``lon`` as separate arrays,
  named.

**Projection.** Local metres are a **transverse Mercator** projection of the WGS84 ellipsoid
centred on the origin (``+proj=tmerc +lat_0=<lat> +lon_0=<lon> +k_0=1``, PROJ's exact
Poder/Engsager algorithm), through one cached :class:`pyproj.Transformer` per origin. Why
transverse Mercator rather than azimuthal equidistant: it is *conformal*, so cells stay square
and right-angled and a leg's bearing on the map is its bearing over the ground (what an
autopilot flies and what an operator reads on a map); its scale error grows as
``x^2 / (2 R^2)`` with the distance ``x`` east of the origin -- 1.2e-8 at 1 km, 1.2e-4 at the
100 km the model allows -- and it is exact along the origin's meridian. Both projections are
far below a GNSS fix at swarm scale; the conformal one keeps the grid's geometry. The grid's
x axis is the projection's east axis: 1 km east of the origin lies 8.6 cm south of the
origin's parallel at 47 deg (a straight line is not a parallel); the previous tangent-plane
code and the emulator's sphere kept the parallel and differed from each other by ~2 m over
440 m -- now there is one Earth model.

**Area polygon.** ``scenario.area.polygon`` (``[[lon, lat], ...]``, needs ``area.origin``) cuts
the grid: a cell whose centre lies outside it is no-fly for every planner
(:func:`cells_in_area`, shapely's vectorised ``contains_xy`` in local metres; a centre exactly
on the boundary counts as outside).

All functions are pure and vectorised: arrays broadcast, shapes are stated per function.

Why one file of ~500 lines: the geometry is one job, and issue 14 asks for it in *one* module
(four copies of it had drifted apart); splitting frames from the polygon would put two Earth
models a file apart again.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sim.errors import SwarmplanError

if TYPE_CHECKING:  # pyproj and shapely load on first use: sim.grid (every env) needs neither
    import shapely
    from pyproj import Geod, Transformer
    from pyproj.enums import TransformDirection

    from sim.config_sections import AreaConfig, GridConfig

__all__ = [
    "GriddedArea",
    "GeoError",
    "GeoOrigin",
    "DEFAULT_ORIGIN",
    "WGS84_A_M",
    "WGS84_F",
    "radii_of_curvature_m",
    "local_to_wgs84",
    "wgs84_to_local",
    "geodesic_distance_m",
    "cell_center_local_m",
    "cell_centers_local_m",
    "local_to_cell",
    "cell_center_wgs84",
    "cell_centers_wgs84",
    "cell_corners_wgs84",
    "wgs84_to_cell",
    "scenario_origin",
    "oriented_origin",
    "area_ring_lonlat",
    "area_polygon_local_m",
    "polygon_problems",
    "cells_in_area",
    "area_from_polygon",
]


class GriddedArea(Protocol):
    """What the geometry reads of a scenario: its area, its grid and the sizes derived from
    them (:class:`sim.config.Scenario` is one). A protocol, so that this module never imports
    the scenario whose validator calls it (:func:`cells_in_area`, :func:`polygon_problems`)."""

    @property
    def area(self) -> AreaConfig: ...

    @property
    def grid(self) -> GridConfig: ...

    @property
    def n_cells(self) -> int: ...

    @property
    def cell_size_m(self) -> tuple[float, float]:
        """(height_m, width_m) of one cell."""
        ...


WGS84_A_M = 6_378_137.0  #: semi-major axis (m)
WGS84_F = 1.0 / 298.257223563  #: flattening
_E2 = WGS84_F * (2.0 - WGS84_F)


@functools.lru_cache(maxsize=1)
def _geod() -> Geod:
    from pyproj import Geod

    return Geod(ellps="WGS84")


@functools.lru_cache(maxsize=1)
def _directions() -> tuple[TransformDirection, TransformDirection]:
    from pyproj.enums import TransformDirection

    return TransformDirection.FORWARD, TransformDirection.INVERSE


class GeoError(SwarmplanError, ValueError):
    """A position or an area that cannot be placed on Earth; the message names the value and
    the fix."""


@dataclass(frozen=True, eq=False)
class GeoOrigin:
    """WGS84 position of the area's south-west corner, the origin of the local frame.

    :param lat_deg: latitude, -89.9..89.9 (the poles are refused: east degenerates there).
    :param lon_deg: longitude, -180..180.
    :param alt_amsl_m: ground altitude above mean sea level at the origin (the home altitude of
        ArduPilot's item 0); mission altitudes are relative to home.
    :param heading_deg: the local frame's turn, clockwise from true north (the grid's
        ``area.heading_deg``); 0: ``x`` east, ``y`` north.
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float = 0.0
    heading_deg: float = 0.0

    def __post_init__(self) -> None:
        problems = []
        if not (math.isfinite(self.lat_deg) and -89.9 <= self.lat_deg <= 89.9):
            problems.append(f"origin latitude {self.lat_deg} is outside -89.9..89.9 degrees")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            problems.append(f"origin longitude {self.lon_deg} is outside -180..180 degrees")
        if not (math.isfinite(self.alt_amsl_m) and -500.0 <= self.alt_amsl_m <= 9000.0):
            problems.append(f"origin altitude {self.alt_amsl_m} m is outside -500..9000 m AMSL")
        if not (math.isfinite(self.heading_deg) and -360.0 <= self.heading_deg <= 360.0):
            problems.append(f"origin heading {self.heading_deg} is outside -360..360 degrees")
        if problems:
            raise GeoError("; ".join(problems) + "; give the area's south-west corner as LAT,LON")

    # equal by value whatever the subclass (mavlink_bridge.geodesy.GeoOrigin adapts the errors)
    def _key(self) -> tuple[float, float, float, float]:
        return (
            float(self.lat_deg),
            float(self.lon_deg),
            float(self.alt_amsl_m),
            float(self.heading_deg) % 360.0,
        )

    def turned(self, heading_deg: float) -> GeoOrigin:
        """The same place with the local frame turned to ``heading_deg`` (same class)."""
        if float(heading_deg) % 360.0 == float(self.heading_deg) % 360.0:
            return self
        return replace(self, heading_deg=float(heading_deg))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GeoOrigin):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    @classmethod
    def parse(cls, text: str) -> GeoOrigin:
        """``"LAT,LON"`` or ``"LAT,LON,ALT_AMSL_M"`` (the ``--origin`` flag)."""
        parts = [p.strip() for p in text.split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) not in (2, 3):
            raise cls._error(
                f"--origin: {text!r} is not LAT,LON[,ALT_M]; write e.g. --origin 47.3977,8.5456"
            )
        try:
            return cls(*values)
        except (GeoError, ValueError) as err:
            raise cls._error(f"--origin: {err}") from None

    @classmethod
    def _error(cls, message: str) -> Exception:
        """The error type of this class (a subclass may raise its package's own)."""
        return GeoError(message)

    @classmethod
    def from_center(
        cls, lat_deg: float, lon_deg: float, *, scenario: GriddedArea, alt_amsl_m: float = 0.0
    ) -> GeoOrigin:
        """The SW-corner origin of an area whose centre is at ``(lat_deg, lon_deg)`` (turned
        by the scenario's ``area.heading_deg``)."""
        hd = float(scenario.area.heading_deg)
        half_w, half_h = scenario.area.width_m / 2.0, scenario.area.height_m / 2.0
        lat, lon = local_to_wgs84(-half_w, -half_h, origin=cls(lat_deg, lon_deg, alt_amsl_m, hd))
        o = cls(float(lat), float(lon), alt_amsl_m, hd)
        for _ in range(4):  # the projection is the corner's: correct the centre's residual
            clat, clon = local_to_wgs84(half_w, half_h, origin=o)
            o = cls(
                o.lat_deg + lat_deg - float(clat),
                o.lon_deg + lon_deg - float(clon),
                alt_amsl_m,
                hd,
            )
        return o


#: The one default origin (SW corner) of every command: ``serve`` (``SWARMPLAN_HOME_LAT`` /
#: ``_LON``), ``emulate --home``, ``mission build --origin`` and a scenario without
#: ``area.origin``. 25.3 N 51.5 E (Doha, at sea level, so PX4's AMSL and relative altitudes
#: agree); give your field's origin on the command line or in the scenario.
DEFAULT_ORIGIN = GeoOrigin(25.3, 51.5, 0.0)


# ---- WGS84 <-> local metres --------------------------------------------------------------------


@functools.lru_cache(maxsize=256)
def _transformer(lat_deg: float, lon_deg: float) -> Transformer:
    """lon/lat degrees -> local (x east, y north) metres of the tmerc centred on the origin.

    pyproj >= 3.1 makes a Transformer safe to share between threads (one PROJ object per
    thread inside), so one cached instance per origin serves the emulator's and the service's
    threads alike."""
    from pyproj import Transformer

    return Transformer.from_pipeline(
        "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
        f"+step +proj=tmerc +lat_0={lat_deg:.12f} +lon_0={lon_deg:.12f} +k_0=1 +x_0=0 +y_0=0 +ellps=WGS84"
    )


def _xy(a: ArrayLike, b: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    a2, b2 = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    # copies, C-contiguous, shapes kept (np.ascontiguousarray would make a 0-d array 1-d)
    return np.array(a2, order="C"), np.array(b2, order="C")


def _apply(
    t: Transformer, a: ArrayLike, b: ArrayLike, *, inverse: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``t`` over broadcast arrays, shapes kept; scalars take pyproj's fast float path
    (~3 us a call instead of ~15 us: the emulator converts one vehicle at a time)."""
    direction = _directions()[1 if inverse else 0]
    a_arr, b_arr = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if a_arr.ndim == 0 and b_arr.ndim == 0:
        p, q = t.transform(float(a_arr), float(b_arr), direction=direction)
        return np.float64(p), np.float64(q)  # type: ignore[return-value]
    a2, b2 = _xy(a_arr, b_arr)
    p, q = t.transform(a2.ravel(), b2.ravel(), direction=direction)
    return np.asarray(p, dtype=float).reshape(a2.shape), np.asarray(q, dtype=float).reshape(
        a2.shape
    )


def _turn(heading_deg: float) -> tuple[float, float] | None:
    """``(cos, sin)`` of a frame's heading, ``None`` for heading 0 (no work to do)."""
    h = float(heading_deg) % 360.0
    if h == 0.0:
        return None
    r = math.radians(h)
    return math.cos(r), math.sin(r)


def local_to_wgs84(
    x_m: ArrayLike, y_m: ArrayLike, *, origin: GeoOrigin
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Local metres from ``origin`` -> (lat_deg, lon_deg); shapes broadcast (scalars in, numpy
    scalars out). ``x``/``y`` are east/north turned by ``origin.heading_deg`` (see the module
    docstring).

    Longitudes are wrapped to -180..180 (an area may straddle the antimeridian)."""
    t = _transformer(float(origin.lat_deg), float(origin.lon_deg))
    cs = _turn(origin.heading_deg)
    if cs is not None:
        x, y = _xy(x_m, y_m)
        c, s = cs
        x_m, y_m = x * c + y * s, y * c - x * s  # the grid's axes -> east, north
    lon, lat = _apply(t, x_m, y_m, inverse=True)
    return lat, (lon + 180.0) % 360.0 - 180.0


def wgs84_to_local(
    lat_deg: ArrayLike, lon_deg: ArrayLike, *, origin: GeoOrigin
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lat_deg, lon_deg) -> local ``(x_m, y_m)`` from ``origin``; the inverse of
    :func:`local_to_wgs84` (round trip below 1 um within 100 km); shapes broadcast."""
    dlon = (np.asarray(lon_deg, dtype=float) - origin.lon_deg + 180.0) % 360.0 - 180.0
    t = _transformer(float(origin.lat_deg), float(origin.lon_deg))
    e, n = _apply(t, origin.lon_deg + dlon, lat_deg, inverse=False)
    cs = _turn(origin.heading_deg)
    if cs is None:
        return e, n
    c, s = cs
    return e * c - n * s, e * s + n * c  # east, north -> the grid's axes


def radii_of_curvature_m(lat_deg: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(meridional M, prime vertical N) radii of the WGS84 ellipsoid at ``lat_deg`` (any shape):
    the metres per radian of latitude and, times ``cos(lat)``, of longitude."""
    s = np.sin(np.radians(np.asarray(lat_deg, dtype=float)))
    w = 1.0 - _E2 * s * s
    return WGS84_A_M * (1.0 - _E2) / w**1.5, WGS84_A_M / np.sqrt(w)


def geodesic_distance_m(
    lat1_deg: ArrayLike, lon1_deg: ArrayLike, lat2_deg: ArrayLike, lon2_deg: ArrayLike
) -> NDArray[np.float64]:
    """Geodesic distance on the WGS84 ellipsoid (Karney's algorithm, pyproj's ``Geod``);
    shapes broadcast."""
    arrs = np.broadcast_arrays(
        *(np.asarray(v, dtype=float) for v in (lat1_deg, lon1_deg, lat2_deg, lon2_deg))
    )
    a, b, c, d = (np.ascontiguousarray(v).ravel() for v in arrs)
    _, _, dist = _geod().inv(b, a, d, c)
    return np.asarray(dist, dtype=float).reshape(arrs[0].shape)


# ---- cells <-> local metres --------------------------------------------------------------------


def cell_center_local_m(
    row: ArrayLike, col: ArrayLike, *, scenario: GriddedArea
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Centre of cell ``(row, col)`` in the local frame, ``(x_m, y_m)``; row 0 is the north
    edge; shapes broadcast."""
    ch, cw = scenario.cell_size_m
    r = np.asarray(row, dtype=float)
    c = np.asarray(col, dtype=float)
    return (c + 0.5) * cw, (scenario.grid.rows - r - 0.5) * ch


def cell_centers_local_m(scenario: GriddedArea) -> NDArray[np.float64]:
    """Centre of every cell, shape ``(n_cells, 2)`` as ``[x_m, y_m]`` in row-major order."""
    r, c = np.divmod(np.arange(scenario.n_cells), scenario.grid.cols)
    x, y = cell_center_local_m(r, c, scenario=scenario)
    return np.stack([x, y], axis=1)


def local_to_cell(
    x_m: ArrayLike, y_m: ArrayLike, *, scenario: GriddedArea, clip: bool = False
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(row, col) of the cell holding each local position; int64 arrays, shapes broadcast.

    Edges belong to the cell to the north/east, except the area's outer edges, which belong to
    the area (a cell's own corners map into the grid). Outside the area both are ``-1``, or,
    with ``clip``, the nearest edge cell."""
    x, y = _xy(x_m, y_m)
    ch, cw = scenario.cell_size_m
    rows, cols = scenario.grid.rows, scenario.grid.cols
    col = np.clip((x // cw).astype(np.int64), 0, cols - 1)
    row = np.clip(rows - 1 - (y // ch).astype(np.int64), 0, rows - 1)
    if clip:
        return row, col
    eps = 1e-6
    inside = (x >= -eps) & (x <= scenario.area.width_m + eps)
    inside &= (y >= -eps) & (y <= scenario.area.height_m + eps)
    return np.where(inside, row, -1), np.where(inside, col, -1)


# ---- cells <-> WGS84 ---------------------------------------------------------------------------


def cell_center_wgs84(
    row: ArrayLike, col: ArrayLike, *, origin: GeoOrigin, scenario: GriddedArea
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """WGS84 ``(lat_deg, lon_deg)`` of the centre of cell ``(row, col)``; shapes broadcast.
    The grid is turned by the scenario's ``area.heading_deg`` (:func:`oriented_origin`)."""
    x, y = cell_center_local_m(row, col, scenario=scenario)
    return local_to_wgs84(x, y, origin=oriented_origin(origin, scenario))


def cell_centers_wgs84(
    scenario: GriddedArea, origin: GeoOrigin | None = None
) -> NDArray[np.float64]:
    """``[lon, lat]`` of every cell centre, shape ``(n_cells, 2)`` (GeoJSON order), row-major;
    ``origin`` defaults to :func:`scenario_origin`."""
    o = oriented_origin(origin, scenario)
    xy = cell_centers_local_m(scenario)
    lat, lon = local_to_wgs84(xy[:, 0], xy[:, 1], origin=o)
    return np.stack([lon, lat], axis=1)


def cell_corners_wgs84(
    scenario: GriddedArea, origin: GeoOrigin | None = None
) -> NDArray[np.float64]:
    """Each cell's outline as a closed ring ``[lon, lat]``, shape ``(n_cells, 5, 2)``: SW, SE,
    NE, NW, SW (counter-clockwise, as GeoJSON's right-hand rule wants)."""
    o = oriented_origin(origin, scenario)
    ch, cw = scenario.cell_size_m
    xy = cell_centers_local_m(scenario)
    d = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5]])
    pts = xy[:, None, :] + d[None, :, :] * np.array([cw, ch])
    lat, lon = local_to_wgs84(pts[..., 0], pts[..., 1], origin=o)
    return np.stack([lon, lat], axis=-1)


def wgs84_to_cell(
    lat_deg: ArrayLike, lon_deg: ArrayLike, *, origin: GeoOrigin, scenario: GriddedArea
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(row, col) of the cell holding each position, ``-1`` for both outside the grid's
    rectangle (see :func:`local_to_cell`); int64 arrays."""
    x, y = wgs84_to_local(lat_deg, lon_deg, origin=oriented_origin(origin, scenario))
    return local_to_cell(x, y, scenario=scenario)


# ---- the scenario's place on Earth and its polygon ----------------------------------------------


def scenario_origin(scenario: GriddedArea) -> GeoOrigin:
    """The scenario's ``area.origin`` (or :data:`DEFAULT_ORIGIN` when it has none), turned by
    its ``area.heading_deg``."""
    o = scenario.area.origin
    hd = float(scenario.area.heading_deg)
    if o is None:
        return DEFAULT_ORIGIN.turned(hd)
    return GeoOrigin(o.lat, o.lon, o.alt_amsl_m, hd)


def oriented_origin(origin: GeoOrigin | None, scenario: GriddedArea) -> GeoOrigin:
    """``origin`` (default :func:`scenario_origin`) with the scenario's grid heading: the frame
    every cell <-> WGS84 step of that scenario uses, whoever built the origin."""
    if origin is None:
        return scenario_origin(scenario)
    return origin.turned(scenario.area.heading_deg)


def area_ring_lonlat(scenario: GriddedArea, origin: GeoOrigin | None = None) -> list[list[float]]:
    """The area's outline as a closed GeoJSON ring ``[[lon, lat], ...]``: ``area.polygon``
    (closed if it was not), or the grid's rectangle SW, SE, NE, NW, SW."""
    poly = scenario.area.polygon
    if poly is not None:
        ring = [[float(p[0]), float(p[1])] for p in poly]
        if ring[0] != ring[-1]:
            ring.append(list(ring[0]))
        return ring
    o = oriented_origin(origin, scenario)
    w, h = scenario.area.width_m, scenario.area.height_m
    lat, lon = local_to_wgs84([0.0, w, w, 0.0, 0.0], [0.0, 0.0, h, h, 0.0], origin=o)
    return [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]


def _polygon_local(ring_lonlat: Sequence[Sequence[float]], origin: GeoOrigin) -> shapely.Polygon:
    import shapely

    pts = np.asarray(ring_lonlat, dtype=float).reshape(-1, 2)
    x, y = wgs84_to_local(pts[:, 1], pts[:, 0], origin=origin)
    return shapely.Polygon(np.stack([x, y], axis=1))


def area_polygon_local_m(scenario: GriddedArea) -> shapely.Polygon | None:
    """``area.polygon`` in local metres (shapely), ``None`` when the scenario has none."""
    if scenario.area.polygon is None:
        return None
    return _polygon_local(scenario.area.polygon, scenario_origin(scenario))


def polygon_problems(scenario: GriddedArea) -> list[str]:
    """What is wrong with ``area.polygon`` once placed (empty when it is fine or absent): a
    ring that crosses itself, or one that holds no cell centre. Used by :mod:`sim.config`."""
    poly = area_polygon_local_m(scenario)
    if poly is None:
        return []
    if not poly.is_valid:
        import shapely

        why = shapely.is_valid_reason(poly)
        return [
            f"area.polygon: the ring is not a simple polygon ({why}); draw it without crossing edges"
        ]
    if not cells_in_area(scenario).any():
        return [
            "area.polygon: no cell centre lies inside it; check area.origin (the grid's south-west "
            "corner) and area.width_m/height_m, or use more rows/cols"
        ]
    return []


def cells_in_area(scenario: GriddedArea) -> NDArray[np.bool_]:
    """Which cells fly, shape ``(n_cells,)``: True where the cell's centre lies strictly inside
    ``area.polygon``; all True without a polygon. Cells outside are no-fly for every planner
    (the model ANDs this into ``SystemModel.cell_rate_ok``)."""
    poly = area_polygon_local_m(scenario)
    if poly is None:
        return np.ones(scenario.n_cells, dtype=bool)
    import shapely

    xy = cell_centers_local_m(scenario)
    return np.asarray(shapely.contains_xy(poly, xy[:, 0], xy[:, 1]), dtype=bool)


def area_from_polygon(
    ring_lonlat: Sequence[Sequence[float]], *, alt_amsl_m: float = 0.0, heading_deg: float = 0.0
) -> tuple[GeoOrigin, float, float]:
    """The grid that covers a polygon: ``(origin, width_m, height_m)`` of its bounding box in
    the local frame (turned by ``heading_deg``), the origin being the box's south-west corner
    (the corner the grid's rows start from, whatever the heading).

    The first guess is the ring's smallest latitude and longitude; where the projection bends
    the ring below or west of it (south of the equator the parallels curve south) the origin
    moves to the local box's corner. ``ring_lonlat`` is ``[[lon, lat], ...]`` (GeoJSON)."""
    pts = np.asarray(ring_lonlat, dtype=float).reshape(-1, 2)
    hd = float(heading_deg)
    o = GeoOrigin(float(pts[:, 1].min()), float(pts[:, 0].min()), alt_amsl_m, hd)
    for _ in range(6):
        x, y = wgs84_to_local(pts[:, 1], pts[:, 0], origin=o)
        x0, y0 = float(x.min()), float(y.min())
        if x0 >= -1e-6 and y0 >= -1e-6 and (hd % 360.0 == 0.0 or max(x0, y0) < 1e-3):
            break  # turned, the first guess is no corner at all: go to the box's own
        lat, lon = local_to_wgs84(
            x0 if hd % 360.0 else min(x0, 0.0), y0 if hd % 360.0 else min(y0, 0.0), origin=o
        )
        o = GeoOrigin(float(lat), float(lon), alt_amsl_m, hd)
    x, y = wgs84_to_local(pts[:, 1], pts[:, 0], origin=o)
    width = float(x.max() - min(0.0, x.min()))
    height = float(y.max() - min(0.0, y.min()))
    if width <= 0.0 or height <= 0.0:
        raise GeoError(
            "area.polygon: the ring has no extent east-west or north-south; give a real area"
        )
    return o, width, height
