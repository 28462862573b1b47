"""Grid cells <-> WGS84 for the bridge: a thin adaptor over :mod:`sim.geo`, the one geometry.

The bridge, the emulator and the service share one Earth model (WGS84, a transverse Mercator
centred on the area's south-west corner; see :mod:`sim.geo` for the frames and the choice).
This module keeps the names the bridge has always used and one difference: a bad origin
raises the bridge's :class:`~mavlink_bridge.errors.ConfigError` (naming ``--origin``), which
the bridge's CLI prints as one line.

Added here: the MISSION_ITEM_INT integer degrees (:func:`deg_to_e7`, :func:`e7_to_deg`) and the
haversine :func:`ground_distance_m` (a mean-sphere great circle, within 0.5 % of the WGS84
geodesic: use :func:`sim.geo.geodesic_distance_m` where it matters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mavlink_bridge.errors import ConfigError
from sim import geo as _geo
from sim.geo import (
    WGS84_A_M,
    WGS84_F,
    GeoError,
    cell_center_local_m,
    cell_center_wgs84,
    local_to_wgs84,
    radii_of_curvature_m,
    wgs84_to_cell,
    wgs84_to_local,
)

__all__ = [
    "WGS84_A_M",
    "WGS84_F",
    "GeoOrigin",
    "DEFAULT_ORIGIN",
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


@dataclass(frozen=True, eq=False)
class GeoOrigin(_geo.GeoOrigin):
    """:class:`sim.geo.GeoOrigin` whose bad values raise the bridge's ``ConfigError``.

    Equal to a :class:`sim.geo.GeoOrigin` of the same values; every :mod:`sim.geo` function
    takes either."""

    def __post_init__(self) -> None:
        try:
            super().__post_init__()
        except GeoError as err:
            raise ConfigError(str(err)) from None

    @classmethod
    def _error(cls, message: str) -> Exception:
        return ConfigError(message)


#: the one default origin of every command (:data:`sim.geo.DEFAULT_ORIGIN`), as the bridge's type
DEFAULT_ORIGIN = GeoOrigin(
    _geo.DEFAULT_ORIGIN.lat_deg, _geo.DEFAULT_ORIGIN.lon_deg, _geo.DEFAULT_ORIGIN.alt_amsl_m
)


def deg_to_e7(deg: ArrayLike) -> NDArray[np.int64]:
    """Degrees -> int32 degrees * 1e7 as MISSION_ITEM_INT carries them (rounded to nearest)."""
    return np.rint(np.asarray(deg, dtype=float) * 1e7).astype(np.int64)


def e7_to_deg(e7: ArrayLike) -> NDArray[np.float64]:
    return np.asarray(e7, dtype=float) / 1e7


def ground_distance_m(
    lat1_deg: ArrayLike, lon1_deg: ArrayLike, lat2_deg: ArrayLike, lon2_deg: ArrayLike
) -> NDArray:
    """Great-circle (haversine, mean Earth radius) distance between two positions (m)."""
    p1, p2 = np.radians(lat1_deg), np.radians(lat2_deg)
    dp = p2 - p1
    dl = np.radians(np.asarray(lon2_deg, dtype=float) - np.asarray(lon1_deg, dtype=float))
    h = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2.0 * 6_371_008.8 * np.arcsin(np.sqrt(np.minimum(h, 1.0)))
