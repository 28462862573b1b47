"""Grid cells <-> WGS84: where on Earth each cell of a scenario lies.

**Origin.** A :class:`GeoOrigin` is the WGS84 position of the area's *south-west corner*, the
origin of the local frame of :mod:`sim.grid` (x east, y north, metres). The SW corner was chosen
so that the local frame needs no offset; an operator who knows the area's centre instead uses
:meth:`GeoOrigin.from_center`. ``alt_amsl_m`` is the ground's altitude above mean sea level at
the origin (the home altitude of ArduPilot's item 0); mission altitudes are relative to home.

**Projection.** A local tangent plane on the WGS84 ellipsoid: north and east distances are
divided by the meridional and prime-vertical radii of curvature at the origin's latitude. For
the areas a swarm covers (the model allows up to 100 km; the paper's is 440 m) the error is
well under 1 m per km of offset at mid-latitudes, far below a GNSS fix or an acceptance radius;
a full UTM projection would add a dependency for no visible gain. Poles (``|lat| > 89.9``)
are refused because east distances degenerate there.

All functions are pure and vectorised: arrays broadcast, shapes are stated per function.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mavlink_bridge.errors import ConfigError
from sim.config import Scenario

__all__ = [
    "WGS84_A_M",
    "WGS84_F",
    "GeoOrigin",
    "radii_of_curvature_m",
    "local_to_wgs84",
    "wgs84_to_local",
    "cell_center_local_m",
    "cell_center_wgs84",
    "wgs84_to_cell",
    "deg_to_e7",
    "e7_to_deg",
    "ground_distance_m",
]

WGS84_A_M = 6_378_137.0  #: semi-major axis (m)
WGS84_F = 1.0 / 298.257223563  #: flattening
_E2 = WGS84_F * (2.0 - WGS84_F)


@dataclass(frozen=True)
class GeoOrigin:
    """WGS84 position of the area's south-west corner (see the module docstring).

    :param lat_deg: latitude, -89.9..89.9.
    :param lon_deg: longitude, -180..180.
    :param alt_amsl_m: ground altitude above mean sea level at the origin (home altitude).
    """

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float = 0.0

    def __post_init__(self) -> None:
        problems = []
        if not (math.isfinite(self.lat_deg) and -89.9 <= self.lat_deg <= 89.9):
            problems.append(f"origin latitude {self.lat_deg} is outside -89.9..89.9 degrees")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            problems.append(f"origin longitude {self.lon_deg} is outside -180..180 degrees")
        if not (math.isfinite(self.alt_amsl_m) and -500.0 <= self.alt_amsl_m <= 9000.0):
            problems.append(f"origin altitude {self.alt_amsl_m} m is outside -500..9000 m AMSL")
        if problems:
            raise ConfigError("; ".join(problems) + "; give the area's south-west corner as LAT,LON")

    @classmethod
    def parse(cls, text: str) -> GeoOrigin:
        """``"LAT,LON"`` or ``"LAT,LON,ALT_AMSL_M"`` (the ``--origin`` flag)."""
        parts = [p.strip() for p in text.split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) not in (2, 3):
            raise ConfigError(f"--origin: {text!r} is not LAT,LON[,ALT_M]; write e.g. --origin 47.3977,8.5456")
        try:
            return cls(*values)
        except ConfigError as err:
            raise ConfigError(f"--origin: {err}") from None

    @classmethod
    def from_center(cls, lat_deg: float, lon_deg: float, *, scenario: Scenario, alt_amsl_m: float = 0.0) -> GeoOrigin:
        """The SW-corner origin of an area whose centre is at ``(lat_deg, lon_deg)``."""
        half_w, half_h = scenario.area.width_m / 2.0, scenario.area.height_m / 2.0
        lat, lon = local_to_wgs84(-half_w, -half_h, origin=cls(lat_deg, lon_deg, alt_amsl_m))
        o = cls(float(lat), float(lon), alt_amsl_m)
        for _ in range(3):  # the plane's scale is the origin's: correct the centre's residual
            clat, clon = local_to_wgs84(half_w, half_h, origin=o)
            o = cls(o.lat_deg + lat_deg - float(clat), o.lon_deg + lon_deg - float(clon), alt_amsl_m)
        return o


def radii_of_curvature_m(lat_deg: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(meridional M, prime vertical N) radii of the WGS84 ellipsoid at ``lat_deg`` (any shape)."""
    s = np.sin(np.radians(np.asarray(lat_deg, dtype=float)))
    w = 1.0 - _E2 * s * s
    return WGS84_A_M * (1.0 - _E2) / w**1.5, WGS84_A_M / np.sqrt(w)


def local_to_wgs84(x_m: ArrayLike, y_m: ArrayLike, *, origin: GeoOrigin) -> tuple[NDArray, NDArray]:
    """Local (x east, y north) metres from the origin -> (lat_deg, lon_deg); shapes broadcast."""
    m, n = radii_of_curvature_m(origin.lat_deg)
    lat = origin.lat_deg + np.degrees(np.asarray(y_m, dtype=float) / m)
    lon = origin.lon_deg + np.degrees(np.asarray(x_m, dtype=float) / (n * math.cos(math.radians(origin.lat_deg))))
    lon = (lon + 180.0) % 360.0 - 180.0
    return lat, lon


def wgs84_to_local(lat_deg: ArrayLike, lon_deg: ArrayLike, *, origin: GeoOrigin) -> tuple[NDArray, NDArray]:
    """(lat_deg, lon_deg) -> local (x_m east, y_m north) from the origin; inverse of
    :func:`local_to_wgs84`; shapes broadcast."""
    m, n = radii_of_curvature_m(origin.lat_deg)
    dlon = (np.asarray(lon_deg, dtype=float) - origin.lon_deg + 180.0) % 360.0 - 180.0
    x = np.radians(dlon) * n * math.cos(math.radians(origin.lat_deg))
    y = np.radians(np.asarray(lat_deg, dtype=float) - origin.lat_deg) * m
    return x, y


def cell_center_local_m(row: ArrayLike, col: ArrayLike, *, scenario: Scenario) -> tuple[NDArray, NDArray]:
    """Centre of cell ``(row, col)`` in the local frame (x_m, y_m); row 0 is the north edge."""
    ch, cw = scenario.cell_size_m
    r = np.asarray(row, dtype=float)
    c = np.asarray(col, dtype=float)
    return (c + 0.5) * cw, (scenario.grid.rows - r - 0.5) * ch


def cell_center_wgs84(row: ArrayLike, col: ArrayLike, *, origin: GeoOrigin, scenario: Scenario) -> tuple[NDArray, NDArray]:
    """WGS84 (lat_deg, lon_deg) of the centre of cell ``(row, col)``; shapes broadcast."""
    x, y = cell_center_local_m(row, col, scenario=scenario)
    return local_to_wgs84(x, y, origin=origin)


def wgs84_to_cell(lat_deg: ArrayLike, lon_deg: ArrayLike, *, origin: GeoOrigin, scenario: Scenario) -> tuple[NDArray, NDArray]:
    """(row, col) of the cell containing each position, ``-1`` for both outside the area.

    Edges belong to the cell to the north/east except on the area's outer edges, which belong
    to the area (so a cell's own corners map into the grid). Returns int64 arrays.
    """
    x, y = wgs84_to_local(lat_deg, lon_deg, origin=origin)
    ch, cw = scenario.cell_size_m
    rows, cols = scenario.grid.rows, scenario.grid.cols
    eps = 1e-6
    inside = (x >= -eps) & (x <= scenario.area.width_m + eps) & (y >= -eps) & (y <= scenario.area.height_m + eps)
    col = np.clip(np.floor(x / cw).astype(np.int64), 0, cols - 1)
    row = np.clip(rows - 1 - np.floor(y / ch).astype(np.int64), 0, rows - 1)
    return np.where(inside, row, -1), np.where(inside, col, -1)


def deg_to_e7(deg: ArrayLike) -> NDArray[np.int64]:
    """Degrees -> int32 degrees * 1e7 as MISSION_ITEM_INT carries them (rounded to nearest)."""
    return np.rint(np.asarray(deg, dtype=float) * 1e7).astype(np.int64)


def e7_to_deg(e7: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(e7, dtype=float) / 1e7


def ground_distance_m(lat1_deg: ArrayLike, lon1_deg: ArrayLike, lat2_deg: ArrayLike, lon2_deg: ArrayLike) -> NDArray:
    """Great-circle (haversine, mean Earth radius) distance between two positions (m)."""
    p1, p2 = np.radians(lat1_deg), np.radians(lat2_deg)
    dp = p2 - p1
    dl = np.radians(np.asarray(lon2_deg, dtype=float) - np.asarray(lon1_deg, dtype=float))
    h = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2.0 * 6_371_008.8 * np.arcsin(np.sqrt(np.minimum(h, 1.0)))
