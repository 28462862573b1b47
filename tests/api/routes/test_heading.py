"""A turned grid (``area.heading_deg``) end to end: the service plans it, the bridge builds the
waypoints on the turned cells, the emulator flies them, telemetry maps back onto the same cells
(visits counted), and the exported cells are turned on Earth."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pyproj import Geod

from api.main import create_app

AUTH = {"Authorization": "Bearer test-key-0123456789"}  # conftest.API_KEY
GEOD = Geod(ellps="WGS84")
HEADING = 40.0


def test_a_turned_grid_flies_and_its_cells_turn_on_the_map(settings_factory, wait_for):
    settings = settings_factory(
        emulate=3, emulator_speedup=10.0, emulator_recharge_s=None, mission_timeout_s=90.0
    )
    area = {
        "origin": {"lat": settings.home_lat, "lon": settings.home_lon},
        "width_m": 440.0,
        "height_m": 440.0,
        "heading_deg": HEADING,
    }
    with TestClient(create_app(settings), headers=AUTH) as client:
        wait_for("3 vehicles", lambda: client.get("/vehicles").json()["count"] >= 3, timeout_s=15)
        r = client.post("/missions", json={"planner": "greedy", "n_vehicles": 3, "area": area})
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        m = wait_for(
            "the mission to end",
            lambda: (
                (x := client.get(f"/missions/{mid}").json())["state"]
                in ("completed", "failed", "interrupted")
                and x
            ),
            timeout_s=90,
        )
        assert m["state"] == "completed", m["reason"]
        # the flown positions landed on the planned (turned) cells: demand served, visits counted
        assert m["demand_satisfaction"] > 0.5 and sum(u["visits"] for u in m["uavs"]) > 10
        gj = client.get(f"/missions/{mid}/export", params={"format": "geojson"}).json()
    corners = {  # each cell's outline starts at its SW corner (in the grid's frame)
        (f["properties"]["row"], f["properties"]["col"]): f["geometry"]["coordinates"][0][0]
        for f in gj["features"]
        if f["properties"]["kind"] == "cell"
    }
    sw, se, nw = corners[(4, 0)], corners[(4, 4)], corners[(0, 0)]
    az_row, _, d_row = GEOD.inv(sw[0], sw[1], se[0], se[1])
    az_col, _, _ = GEOD.inv(sw[0], sw[1], nw[0], nw[1])
    assert az_row % 360 == pytest.approx(HEADING + 90.0, abs=0.01)
    assert az_col % 360 == pytest.approx(HEADING, abs=0.01)
    assert d_row == pytest.approx(352.0, abs=0.01)
    assert np.isfinite(sw).all()
