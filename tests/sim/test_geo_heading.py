"""``area.heading_deg``: a grid turned clockwise about its south-west corner. The model and the
planners see only the grid; cells, routes, the fence and exports turn together on Earth."""

from __future__ import annotations

import numpy as np
import pytest
from pyproj import Geod

from sim import geo
from sim.config import parse_scenario
from sim.errors import ScenarioError

GEOD = Geod(ellps="WGS84")
ORIGIN = {"lat": 47.397742, "lon": 8.545594}


def turned(heading_deg: float, **area) -> object:
    a = {"origin": ORIGIN, "heading_deg": heading_deg}
    a.update(area)
    return parse_scenario({"area": a})


def bearing_and_distance(a_lonlat, b_lonlat) -> tuple[float, float]:
    az, _, d = GEOD.inv(a_lonlat[0], a_lonlat[1], b_lonlat[0], b_lonlat[1])
    return float(az) % 360.0, float(d)


@pytest.mark.parametrize("heading", [0.0, 30.0, 90.0, 200.0, -45.0])
def test_rows_run_along_heading_plus_90_and_columns_toward_heading(heading):
    sc = turned(heading)
    lonlat = geo.cell_centers_wgs84(sc)
    sw, se, nw = lonlat[20], lonlat[24], lonlat[0]  # (4, 0), (4, 4), (0, 0) on the 5 x 5 grid
    az_row, d_row = bearing_and_distance(sw, se)
    az_col, d_col = bearing_and_distance(sw, nw)
    assert az_row == pytest.approx((heading + 90.0) % 360.0, abs=1e-3)
    assert az_col == pytest.approx(heading % 360.0, abs=1e-3)
    assert d_row == pytest.approx(4 * 88.0, abs=1e-3) and d_col == pytest.approx(352.0, abs=1e-3)
    # the SW corner of the SW cell is the origin, whatever the heading
    corners = geo.cell_corners_wgs84(sc)
    assert corners[20, 0].tolist() == pytest.approx([ORIGIN["lon"], ORIGIN["lat"]], abs=1e-12)


def test_a_turned_grid_differs_from_the_plain_one_and_360_is_0():
    plain, t30, t360 = turned(0.0), turned(30.0), turned(360.0)
    assert np.array_equal(geo.cell_centers_wgs84(plain), geo.cell_centers_wgs84(t360))
    a, b = geo.cell_centers_wgs84(plain), geo.cell_centers_wgs84(t30)
    _, _, d = GEOD.inv(a[:, 0], a[:, 1], b[:, 0], b[:, 1])
    assert d[20] > 10.0  # the SW cell's centre swings ~23 m about the corner
    assert d.max() > 150.0  # the NE cell's swings most


def test_cells_round_trip_whoever_built_the_origin():
    sc = turned(37.0)
    o_plain = geo.GeoOrigin(ORIGIN["lat"], ORIGIN["lon"])  # heading 0: the scenario turns it
    r, c = np.divmod(np.arange(sc.n_cells), sc.grid.cols)
    lat, lon = geo.cell_center_wgs84(r, c, origin=o_plain, scenario=sc)
    r2, c2 = geo.wgs84_to_cell(lat, lon, origin=o_plain, scenario=sc)
    assert np.array_equal(r, r2) and np.array_equal(c, c2)
    assert geo.oriented_origin(o_plain, sc).heading_deg == 37.0
    assert geo.scenario_origin(sc) == geo.oriented_origin(None, sc)
    assert geo.scenario_origin(sc) != o_plain  # the heading is part of the frame


def test_local_frame_round_trips_with_a_heading():
    o = geo.GeoOrigin(-33.9, 151.2, 0.0, 123.0)
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-5000, 5000, (2, 500))
    lat, lon = geo.local_to_wgs84(x, y, origin=o)
    x2, y2 = geo.wgs84_to_local(lat, lon, origin=o)
    assert np.max(np.hypot(x2 - x, y2 - y)) < 1e-3
    # distances are the geodesic ones: the turn is rigid
    d = geo.geodesic_distance_m(o.lat_deg, o.lon_deg, lat, lon)
    assert np.max(np.abs(d - np.hypot(x, y))) < 1e-2


def test_the_outline_and_the_polygon_cut_turn_with_the_grid():
    # a rectangle drawn at 30 degrees: its turned bounding box is the rectangle itself, and every
    # cell of a grid cut from it flies; the same ring boxed at heading 0 is much larger
    o30 = geo.GeoOrigin(ORIGIN["lat"], ORIGIN["lon"], 0.0, 30.0)
    xs, ys = np.array([(0, 0), (500, 0), (500, 300), (0, 300), (0, 0)], dtype=float).T
    lat, lon = geo.local_to_wgs84(xs, ys, origin=o30)
    ring = [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]
    o, w, h = geo.area_from_polygon(ring, heading_deg=30.0)
    assert (w, h) == (pytest.approx(500.0, abs=0.01), pytest.approx(300.0, abs=0.01))
    _, w0, h0 = geo.area_from_polygon(ring)
    assert w0 * h0 > 1.5 * w * h
    sc = parse_scenario(
        {
            "area": {
                "origin": {"lat": o.lat_deg, "lon": o.lon_deg},
                "heading_deg": 30.0,
                "width_m": w,
                "height_m": h,
                "polygon": ring,
            },
            "grid": {"rows": 3, "cols": 5},
            "strategic": [{"cell": [0, 4], "demand": 1}],
        }
    )
    assert geo.cells_in_area(sc).all()
    outline = np.array(
        geo.area_ring_lonlat(
            sc.model_copy(update={"area": sc.area.model_copy(update={"polygon": None})}), None
        )
    )
    _, _, d = GEOD.inv(outline[:4, 0], outline[:4, 1], lon[:4], lat[:4])
    assert d.max() < 0.05  # the grid's rectangle is the drawn one


def test_a_heading_out_of_range_names_the_field():
    with pytest.raises(ScenarioError, match=r"area\.heading_deg"):
        turned(400.0)
