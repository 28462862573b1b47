"""The swarm's pure setup: argument checks that name every bad field, and start positions that
follow a grid turned by ``area.heading_deg``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.config import parse_scenario
from sim.emulator.kinematics import local_to_geodetic
from sim.emulator.swarm_setup import check_swarm_arguments, start_positions_m
from sim.emulator.types import EmulatorError
from sim.geo import GeoOrigin, cell_center_wgs84
from sim.grid import cell_centers_m

ORIGIN = (47.397742, 8.545594)


def _args(**over):
    base = dict(
        n_vehicles=3,
        base_port=0,
        gcs_port=14550,
        speedup=1.0,
        telemetry_hz=10.0,
        home_lat_lon=ORIGIN,
        signing_key=None,
        gcs_timeout_s=10.0,
        recharge_s=60.0,
        firmware="px4",
        kinematics="point",
        estimator_ready_s=0.0,
        stream_rates_hz=None,
    )
    base.update(over)
    return base


def test_good_arguments_give_the_rates():
    rates = check_swarm_arguments(**_args(stream_rates_hz={"battery_status": 2.0}))
    assert rates[33] == 10.0  # GLOBAL_POSITION_INT at telemetry_hz
    assert rates[147] == 2.0  # BATTERY_STATUS


def test_every_bad_argument_is_named_in_one_error():
    with pytest.raises(EmulatorError) as info:
        check_swarm_arguments(
            **_args(speedup=0.0, firmware="inav", kinematics="rocket", stream_rates_hz={"X": 1})
        )
    msg = str(info.value)
    for field in ("speedup", "firmware: 'inav' is not one of ['ardupilot', 'px4']", "kinematics"):
        assert field in msg
    assert "stream_rates_hz: unknown message 'X'" in msg


def test_unturned_grid_starts_at_the_grid_cell_centres():
    sc = parse_scenario({})
    got = start_positions_m(sc, origin_lat_lon=ORIGIN)
    want = cell_centers_m(sc)[[r * sc.grid.cols + c for r, c in sc.start_cells()]]
    np.testing.assert_array_equal(got, want)


def test_turned_grid_starts_where_the_turned_cells_are():
    sc = parse_scenario({"area": {"heading_deg": 30.0}})
    flat = parse_scenario({})
    got = start_positions_m(sc, origin_lat_lon=ORIGIN)
    rows, cols = zip(*sc.start_cells(), strict=True)
    lat, lon = cell_center_wgs84(
        np.array(rows), np.array(cols), origin=GeoOrigin(*ORIGIN), scenario=sc
    )
    back_lat, back_lon = local_to_geodetic(
        got[:, 0], got[:, 1], origin_lat_deg=ORIGIN[0], origin_lon_deg=ORIGIN[1]
    )
    np.testing.assert_allclose(back_lat, lat, atol=1e-9)
    np.testing.assert_allclose(back_lon, lon, atol=1e-9)
    # same distance from the SW corner as on the unturned grid, turned 30 degrees clockwise
    plain = start_positions_m(flat, origin_lat_lon=ORIGIN)
    np.testing.assert_allclose(np.hypot(*got.T), np.hypot(*plain.T), atol=0.01)
    turn_deg = np.degrees(np.arctan2(plain[:, 1], plain[:, 0]) - np.arctan2(got[:, 1], got[:, 0]))
    assert all(math.isclose(t % 360.0, 30.0, abs_tol=0.01) for t in turn_deg)
