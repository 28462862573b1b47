"""Geodesy: hand-checked values and round trips (pure functions)."""

from __future__ import annotations

import numpy as np
import pytest

from mavlink_bridge.errors import ConfigError
from mavlink_bridge.geodesy import (
    DEFAULT_ORIGIN,
    GeoOrigin,
    cell_center_local_m,
    cell_center_wgs84,
    deg_to_e7,
    ground_distance_m,
    local_to_wgs84,
    radii_of_curvature_m,
    wgs84_to_cell,
    wgs84_to_local,
)
from sim import geo
from sim.geo import geodesic_distance_m


def test_radii_at_equator_and_pole_match_wgs84():
    m, n = radii_of_curvature_m(np.array([0.0, 90.0]))
    assert m[0] == pytest.approx(6_335_439.327, abs=1e-2)  # a (1 - e^2)
    assert n[0] == pytest.approx(6_378_137.0, abs=1e-6)
    assert m[1] == pytest.approx(n[1], rel=1e-12)  # at the pole both are a^2 / b
    assert n[1] == pytest.approx(6_399_593.626, abs=1e-2)


def test_one_kilometre_north_and_east(origin):
    lat, lon = local_to_wgs84(0.0, 1000.0, origin=origin)
    # 1 km of latitude at 47.4 deg: 1000 / M(47.4) rad
    assert float(lat) - origin.lat_deg == pytest.approx(np.degrees(1000 / 6_367_000), rel=2e-3)
    assert ground_distance_m(origin.lat_deg, origin.lon_deg, lat, lon) == pytest.approx(
        1000.0, rel=3e-3
    )
    # the transverse Mercator is exact along the origin's meridian: 1 km north is 1 km of arc
    assert geodesic_distance_m(origin.lat_deg, origin.lon_deg, lat, lon) == pytest.approx(
        1000.0, abs=1e-6
    )
    lat, lon = local_to_wgs84(1000.0, 0.0, origin=origin)
    # 1 km east along the projection's x axis (a straight line, not the parallel) ends
    # x^2 tan(lat) / (2 N) = 8.5 cm south of the origin's parallel (was 0 on the old tangent plane)
    m_lat, n_lat = radii_of_curvature_m(origin.lat_deg)
    south_m = 1000.0**2 * np.tan(np.radians(origin.lat_deg)) / (2 * float(n_lat))
    assert (float(lat) - origin.lat_deg) * np.radians(1) * float(m_lat) == pytest.approx(
        -south_m, rel=1e-3
    )
    assert ground_distance_m(origin.lat_deg, origin.lon_deg, lat, lon) == pytest.approx(
        1000.0, rel=3e-3
    )
    assert geodesic_distance_m(origin.lat_deg, origin.lon_deg, lat, lon) == pytest.approx(
        1000.0, abs=1e-4
    )


def test_local_round_trip_is_exact_to_micrometres(origin):
    rng = np.random.default_rng(0)
    x = rng.uniform(-5000, 5000, 1000)
    y = rng.uniform(-5000, 5000, 1000)
    lat, lon = local_to_wgs84(x, y, origin=origin)
    x2, y2 = wgs84_to_local(lat, lon, origin=origin)
    assert np.max(np.abs(x2 - x)) < 1e-6 and np.max(np.abs(y2 - y)) < 1e-6


def test_antimeridian_wraps():
    o = GeoOrigin(0.0, 179.9999)
    lat, lon = local_to_wgs84(100.0, 0.0, origin=o)
    assert -180.0 <= float(lon) < -179.99
    x, _ = wgs84_to_local(lat, lon, origin=o)
    assert float(x) == pytest.approx(100.0, abs=1e-6)


def test_cell_centres_follow_the_grid_convention(scenario, origin):
    # 440 m / 5 = 88 m cells; row 0 north, col 0 west
    x, y = cell_center_local_m(4, 0, scenario=scenario)
    assert (float(x), float(y)) == (44.0, 44.0)  # SW cell
    x, y = cell_center_local_m(0, 4, scenario=scenario)
    assert (float(x), float(y)) == (396.0, 396.0)  # NE cell
    lat_sw, lon_sw = cell_center_wgs84(4, 0, origin=origin, scenario=scenario)
    lat_ne, lon_ne = cell_center_wgs84(0, 4, origin=origin, scenario=scenario)
    assert lat_ne > lat_sw and lon_ne > lon_sw


def test_every_cell_centre_maps_back_to_its_cell(scenario, origin):
    r, c = np.divmod(np.arange(scenario.n_cells), scenario.grid.cols)
    lat, lon = cell_center_wgs84(r, c, origin=origin, scenario=scenario)
    r2, c2 = wgs84_to_cell(lat, lon, origin=origin, scenario=scenario)
    assert np.array_equal(r, r2) and np.array_equal(c, c2)
    # and the e7 rounding MISSION_ITEM_INT applies does not move any centre out of its cell
    r3, c3 = wgs84_to_cell(
        deg_to_e7(lat) / 1e7, deg_to_e7(lon) / 1e7, origin=origin, scenario=scenario
    )
    assert np.array_equal(r, r3) and np.array_equal(c, c3)


def test_outside_the_area_is_minus_one(scenario, origin):
    lat, lon = local_to_wgs84(
        np.array([-10.0, 450.0, 10.0]), np.array([10.0, 10.0, 10.0]), origin=origin
    )
    r, c = wgs84_to_cell(lat, lon, origin=origin, scenario=scenario)
    assert r.tolist() == [-1, -1, 4] and c.tolist() == [-1, -1, 0]


def test_from_center_puts_the_centre_in_the_middle(scenario):
    o = GeoOrigin.from_center(47.0, 8.0, scenario=scenario)
    lat, lon = local_to_wgs84(220.0, 220.0, origin=o)
    assert float(lat) == pytest.approx(47.0, abs=1e-7) and float(lon) == pytest.approx(
        8.0, abs=1e-7
    )


@pytest.mark.parametrize("text", ["91,0", "0,181", "abc", "1", "1,2,3,4", "0,0,99999"])
def test_bad_origins_name_the_flag(text):
    with pytest.raises(ConfigError, match="--origin"):
        GeoOrigin.parse(text)


def test_origin_parse_with_altitude():
    assert GeoOrigin.parse(" 47.1, 8.2 ,400") == GeoOrigin(47.1, 8.2, 400.0)


def test_bridge_origin_is_sim_geo_origin():
    o = GeoOrigin(47.1, 8.2, 400.0)
    assert isinstance(o, geo.GeoOrigin)
    assert o == geo.GeoOrigin(47.1, 8.2, 400.0) and hash(o) == hash(geo.GeoOrigin(47.1, 8.2, 400.0))
    assert DEFAULT_ORIGIN == geo.DEFAULT_ORIGIN
    with pytest.raises(ConfigError):
        GeoOrigin(95.0, 0.0)
    with pytest.raises(geo.GeoError):
        geo.GeoOrigin(95.0, 0.0)


def test_bridge_and_sim_geo_agree(scenario, origin):
    r, c = np.divmod(np.arange(scenario.n_cells), scenario.grid.cols)
    lat, lon = cell_center_wgs84(r, c, origin=origin, scenario=scenario)
    lonlat = geo.cell_centers_wgs84(scenario, origin)
    assert np.array_equal(lonlat[:, 0], lon) and np.array_equal(lonlat[:, 1], lat)
