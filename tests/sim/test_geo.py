"""sim.geo, the one geometry: round trips, the WGS84 geodesic, the area polygon's cells, the
scenario's origin and polygon, and one Earth model for the emulator, the bridge and the service."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import Geod

from sim import geo
from sim.config import parse_scenario
from sim.errors import ScenarioError

ORIGINS = [
    geo.GeoOrigin(25.3, 51.5),  # the default
    geo.GeoOrigin(47.397742, 8.545594, 488.0),  # PX4 SITL's home
    geo.GeoOrigin(-33.9, 151.2),  # south of the equator
    geo.GeoOrigin(69.6, 18.9),  # far north
    geo.GeoOrigin(0.0, 179.9995),  # on the antimeridian
]
GEOD = Geod(ellps="WGS84")


@pytest.mark.parametrize("origin", ORIGINS, ids=lambda o: f"{o.lat_deg},{o.lon_deg}")
def test_round_trips_below_a_millimetre(origin):
    rng = np.random.default_rng(1)
    x = rng.uniform(-50_000, 100_000, 2000)
    y = rng.uniform(-50_000, 100_000, 2000)
    lat, lon = geo.local_to_wgs84(x, y, origin=origin)
    assert np.all((-180 <= lon) & (lon < 180))
    x2, y2 = geo.wgs84_to_local(lat, lon, origin=origin)
    assert np.max(np.hypot(x2 - x, y2 - y)) < 1e-3
    # and the other way: WGS84 -> local -> WGS84, measured on the ellipsoid
    lat3, lon3 = geo.local_to_wgs84(x2, y2, origin=origin)
    _, _, d = GEOD.inv(lon, lat, lon3, lat3)
    assert np.max(d) < 1e-3


def test_scalars_stay_scalars_and_shapes_broadcast():
    o = ORIGINS[0]
    lat, lon = geo.local_to_wgs84(10.0, 20.0, origin=o)
    assert np.ndim(lat) == 0 and np.ndim(lon) == 0
    lat, lon = geo.local_to_wgs84(np.zeros((3, 4)), 5.0, origin=o)
    assert lat.shape == (3, 4) and lon.shape == (3, 4)
    x, y = geo.wgs84_to_local(lat, lon, origin=o)
    assert x.shape == (3, 4) and np.allclose(y, 5.0, atol=1e-6)


@pytest.mark.parametrize("origin", ORIGINS[:4], ids=lambda o: f"{o.lat_deg},{o.lon_deg}")
def test_a_known_point_against_the_wgs84_geodesic(origin):
    # 1 km due north along the geodesic (pyproj's Geod, Karney) is local (0, 1000): the
    # transverse Mercator is exact along the origin's meridian
    lon1, lat1, _ = GEOD.fwd(origin.lon_deg, origin.lat_deg, 0.0, 1000.0)
    x, y = geo.wgs84_to_local(lat1, lon1, origin=origin)
    assert abs(float(x)) < 1e-6 and float(y) == pytest.approx(1000.0, abs=1e-3)
    # within 2 km every local distance from the origin is the geodesic distance to < 1 mm
    rng = np.random.default_rng(2)
    x = rng.uniform(-2000, 2000, 500)
    y = rng.uniform(-2000, 2000, 500)
    lat, lon = geo.local_to_wgs84(x, y, origin=origin)
    d = geo.geodesic_distance_m(origin.lat_deg, origin.lon_deg, lat, lon)
    assert np.max(np.abs(d - np.hypot(x, y))) < 1e-3


def test_geodesic_distance_matches_pyproj():
    _, _, d = GEOD.inv(8.0, 47.0, 8.01, 47.01)
    assert float(geo.geodesic_distance_m(47.0, 8.0, 47.01, 8.01)) == pytest.approx(d, abs=1e-9)


# ---- cells --------------------------------------------------------------------------------------

#: an L drawn by hand on the paper's 5 x 5 grid of 88 m cells: the west two columns and the
#: south two rows, [x_m, y_m] counter-clockwise from the south-west corner
L_LOCAL = [(0.0, 0.0), (440.0, 0.0), (440.0, 176.0), (176.0, 176.0), (176.0, 440.0), (0.0, 440.0)]
L_CELLS = np.array(
    [
        [1, 1, 0, 0, 0],
        [1, 1, 0, 0, 0],
        [1, 1, 0, 0, 0],
        [1, 1, 1, 1, 1],
        [1, 1, 1, 1, 1],
    ],
    dtype=bool,
)


def l_ring(origin: geo.GeoOrigin, local=L_LOCAL) -> list[list[float]]:
    xs, ys = np.array(local).T
    lat, lon = geo.local_to_wgs84(xs, ys, origin=origin)
    return [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]


def l_scenario(origin: geo.GeoOrigin = ORIGINS[0], **extra):
    data = {
        "area": {
            "origin": {"lat": origin.lat_deg, "lon": origin.lon_deg},
            "polygon": l_ring(origin),
        },
        "strategic": [
            {"cell": [0, 0], "demand": 2},
            {"cell": [4, 4], "demand": 2},
            {"cell": [3, 2], "demand": 1},
        ],
    }
    data.update(extra)
    return parse_scenario(data)


@pytest.mark.parametrize("origin", ORIGINS, ids=lambda o: f"{o.lat_deg},{o.lon_deg}")
def test_polygon_mask_on_a_hand_drawn_l(origin):
    sc = l_scenario(origin)
    mask = geo.cells_in_area(sc)
    assert mask.shape == (25,) and mask.dtype == bool
    assert np.array_equal(mask.reshape(5, 5), L_CELLS)


def test_no_polygon_means_every_cell():
    sc = parse_scenario({})
    assert geo.cells_in_area(sc).all() and geo.cells_in_area(sc).shape == (25,)
    assert geo.area_polygon_local_m(sc) is None


def test_cell_centres_and_back():
    sc = l_scenario()
    o = geo.scenario_origin(sc)
    r, c = np.divmod(np.arange(sc.n_cells), sc.grid.cols)
    lat, lon = geo.cell_center_wgs84(r, c, origin=o, scenario=sc)
    r2, c2 = geo.wgs84_to_cell(lat, lon, origin=o, scenario=sc)
    assert np.array_equal(r, r2) and np.array_equal(c, c2)
    lonlat = geo.cell_centers_wgs84(sc)
    assert np.array_equal(lonlat[:, 0], lon) and np.array_equal(lonlat[:, 1], lat)
    # a cell's outline holds its centre; SW corner of the SW cell is the origin
    corners = geo.cell_corners_wgs84(sc)
    assert corners.shape == (25, 5, 2)
    assert corners[20, 0].tolist() == pytest.approx([o.lon_deg, o.lat_deg], abs=1e-12)
    assert geo.cell_center_local_m(4, 0, scenario=sc) == (44.0, 44.0)
    assert geo.local_to_cell(-1.0, 5.0, scenario=sc) == (-1, -1)
    row, col = geo.local_to_cell(-1.0, 5.0, scenario=sc, clip=True)
    assert np.ndim(row) == 0 and (int(row), int(col)) == (4, 0)  # scalars in, scalars out
    assert np.ndim(geo.wgs84_to_cell(25.3001, 51.5001, origin=o, scenario=sc)[0]) == 0


def test_area_from_polygon_covers_the_ring_south_of_the_equator():
    # south of the equator the parallels curve south: the bbox corner moves so that the whole
    # ring has x, y >= 0 in the grid's frame
    o = geo.GeoOrigin(-33.9, 151.2)
    ring = l_ring(o, [(0, 0), (3000, 0), (3000, 2000), (0, 2000)])
    origin, w, h = geo.area_from_polygon(ring)
    pts = np.array(ring)
    x, y = geo.wgs84_to_local(pts[:, 1], pts[:, 0], origin=origin)
    assert x.min() >= -1e-6 and y.min() >= -1e-6
    assert x.max() <= w + 1e-6 and y.max() <= h + 1e-6
    assert w == pytest.approx(3000.0, abs=0.01) and h == pytest.approx(2000.0, abs=1.0)


def test_from_center_puts_the_centre_in_the_middle():
    sc = parse_scenario({})
    o = geo.GeoOrigin.from_center(47.0, 8.0, scenario=sc)
    lat, lon = geo.local_to_wgs84(220.0, 220.0, origin=o)
    assert float(lat) == pytest.approx(47.0, abs=1e-9) and float(lon) == pytest.approx(
        8.0, abs=1e-9
    )


# ---- the scenario's origin and polygon ------------------------------------------------------------


def test_scenario_origin_defaults_to_the_one_default():
    assert geo.scenario_origin(parse_scenario({})) == geo.DEFAULT_ORIGIN
    sc = parse_scenario({"area": {"origin": {"lat": 47.1, "lon": 8.2, "alt_amsl_m": 400}}})
    assert geo.scenario_origin(sc) == geo.GeoOrigin(47.1, 8.2, 400.0)


def test_start_cells_are_inside_the_polygon():
    sc = l_scenario(uav={"count": 4, "max_count": 12})
    mask = geo.cells_in_area(sc)
    starts = sc.start_cells()
    assert len(starts) == 12 and len(set(starts)) == 12
    assert all(mask[r * 5 + c] for r, c in starts)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"origin": None}, "area.polygon: needs area.origin"),
        ({"polygon": [[51.5, 25.3], [51.5, 25.3], [51.5, 25.3]]}, "area.polygon"),
    ],
)
def test_area_problems_name_the_field(change, field):
    area = {"origin": {"lat": 25.3, "lon": 51.5}, "polygon": l_ring(ORIGINS[0])}
    area.update(change)
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        parse_scenario({"area": area, "strategic": []})


def test_polygon_refusals():
    o = ORIGINS[0]
    with pytest.raises(
        ScenarioError, match=r"strategic\.0\.cell: \[0, 4\] lies outside area\.polygon"
    ):
        l_scenario(strategic=[{"cell": [0, 4], "demand": 1}])
    with pytest.raises(ScenarioError, match=r"uav\.start_cells\.0: \[0, 4\] lies outside"):
        l_scenario(uav={"start_cells": [[0, 4]]})
    with pytest.raises(ScenarioError, match="not a simple polygon"):  # a bow tie crosses itself
        parse_scenario(
            {
                "area": {
                    "origin": {"lat": 25.3, "lon": 51.5},
                    "polygon": l_ring(o, [(0, 0), (440, 440), (440, 0), (0, 440)]),
                },
                "strategic": [],
            }
        )
    with pytest.raises(ScenarioError, match="no cell centre lies inside"):  # 10 km away
        parse_scenario(
            {
                "area": {
                    "origin": {"lat": 25.3, "lon": 51.5},
                    "polygon": l_ring(o, [(10_000, 0), (10_400, 0), (10_400, 400)]),
                },
                "strategic": [],
            }
        )
    with pytest.raises(ScenarioError, match=r"uav\.max_count: 17 UAVs cannot fit on the 16 cells"):
        l_scenario(uav={"count": 4, "max_count": 17})


def test_scenario_with_polygon_survives_a_json_round_trip():
    sc = l_scenario()
    again = parse_scenario(sc.model_dump(mode="json"))
    assert again == sc and np.array_equal(geo.cells_in_area(again), geo.cells_in_area(sc))


# ---- one Earth model ------------------------------------------------------------------------------


def test_the_emulator_and_the_bridge_use_sim_geo():
    from mavlink_bridge import geodesy
    from sim.emulator.kinematics import geodetic_to_local, local_to_geodetic

    o = ORIGINS[1]
    e = np.array([0.0, 440.0, 123.4])
    n = np.array([440.0, 0.0, -56.7])
    lat_e, lon_e = local_to_geodetic(e, n, origin_lat_deg=o.lat_deg, origin_lon_deg=o.lon_deg)
    lat_b, lon_b = geodesy.local_to_wgs84(e, n, origin=geodesy.GeoOrigin(o.lat_deg, o.lon_deg))
    lat_g, lon_g = geo.local_to_wgs84(e, n, origin=o)
    assert np.array_equal(lat_e, lat_g) and np.array_equal(lon_e, lon_g)
    assert np.array_equal(lat_b, lat_g) and np.array_equal(lon_b, lon_g)
    e2, n2 = geodetic_to_local(lat_g, lon_g, origin_lat_deg=o.lat_deg, origin_lon_deg=o.lon_deg)
    assert np.max(np.abs(e2 - e)) < 1e-6 and np.max(np.abs(n2 - n)) < 1e-6


def test_grid_cell_centres_are_geo_s():
    from sim.grid import cell_centers_m, device_cells, device_positions_m

    sc = parse_scenario({})
    assert np.array_equal(cell_centers_m(sc), geo.cell_centers_local_m(sc))
    pos = device_positions_m(sc)
    r, c = geo.local_to_cell(pos[:, 0], pos[:, 1], scenario=sc)
    assert np.array_equal(device_cells(sc, pos), r * 5 + c)
    # 4 devices per cell, placed in their own cell
    assert np.array_equal(np.bincount(device_cells(sc, pos), minlength=25), np.full(25, 4))


def test_the_model_forbids_every_cell_outside_the_polygon():
    from sim.model import SystemModel

    sc = l_scenario()
    model = SystemModel.from_scenario(sc)
    outside = ~geo.cells_in_area(sc)
    assert outside.sum() == 9
    assert not model.cell_rate_ok[outside].any()
