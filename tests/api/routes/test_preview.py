"""POST /missions/preview through the real app (no vehicles): it plans as POST /missions would,
answers the routes as GeoJSON and the planner's predicted figures, stores nothing, needs the key,
validates the body like POST /missions, and plans one preview at a time."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from planner.base import Planner, register_planner

AUTH = {"Authorization": "Bearer test-key-0123456789"}  # conftest.API_KEY

BODY = {
    "planner": "greedy",
    "n_vehicles": 3,
    "strategic": [{"cell": [1, 1], "demand": 3}, {"cell": [3, 3], "demand": 2}],
}


@register_planner("test-slow-preview")
class SlowPlanner(Planner):
    """Hovers, slowly: a preview that takes a while (tests only)."""

    def actions(self, core):  # noqa: D102
        time.sleep(0.05)
        return np.zeros((core.B, core.U), dtype=np.int64)


@register_planner("test-probe")
class ProbePlanner(Planner):
    """Hovers slowly and counts plan() calls that overlap on one instance (tests only)."""

    inside = 0
    overlaps = 0

    def actions(self, core):  # noqa: D102
        time.sleep(0.03)
        return np.zeros((core.B, core.U), dtype=np.int64)

    def plan(self, state=None):  # noqa: D102
        cls = type(self)
        cls.inside += 1
        cls.overlaps += cls.inside > 1
        try:
            return super().plan(state)
        finally:
            cls.inside -= 1


def _kinds(gj, kind):
    return [f for f in gj["features"] if f["properties"]["kind"] == kind]


def test_preview_plans_without_storing(client):
    r = client.post("/missions/preview", json=BODY, headers=AUTH)
    assert r.status_code == 200, r.text
    p = r.json()
    assert p["planner"] == "greedy" and p["grid"] == [5, 5] and p["vehicles"] == [1, 2, 3]
    assert p["on_link"] == []  # no vehicle on this link
    pred = p["plan"]["predicted"]
    assert p["energy_j"] == pred["energy_j"] > 0
    assert p["demand_satisfaction"] == pred["demand_satisfaction"]
    assert p["coverage"] == pred["coverage"]
    assert 0 < p["demand_satisfaction"] <= 1 and 0 < p["coverage"] <= 1
    gj = p["geojson"]
    assert gj["type"] == "FeatureCollection"
    assert len(_kinds(gj, "area")) == 1 and len(_kinds(gj, "cell")) == 25
    strategic = {
        (f["properties"]["row"], f["properties"]["col"]): f["properties"]["demand"]
        for f in _kinds(gj, "cell")
        if f["properties"]["strategic"]
    }
    assert strategic == {(1, 1): 3, (3, 3): 2}
    routes = _kinds(gj, "route")
    assert sorted(f["properties"]["sysid"] for f in routes) == [1, 2, 3]
    by_slot = {u["id"]: u["cells"] for u in p["plan"]["uavs"]}
    for f in routes:  # each route is its UAV's planned cells, positions [lon, lat] near home
        assert f["properties"]["cells"][0] == by_slot[f["properties"]["slot"]][0]
        for lon, lat in f["geometry"]["coordinates"]:
            assert abs(lat - 25.3) < 0.01 and abs(lon - 51.5) < 0.01
    # nothing stored, nothing logged
    assert client.get("/missions", headers=AUTH).json()["count"] == 0


def test_preview_is_the_plan_post_missions_makes(client):
    p = client.post("/missions/preview", json=BODY, headers=AUTH).json()
    m = client.post("/missions", json={**BODY, "start": False}, headers=AUTH)
    assert m.status_code == 201, m.text
    plan = client.get(f"/missions/{m.json()['id']}/plan", headers=AUTH).json()
    assert plan["plan"]["uavs"] == p["plan"]["uavs"]
    assert plan["plan"]["predicted"] == p["plan"]["predicted"]
    assert client.get("/missions", headers=AUTH).json()["count"] == 1  # only the created one


def test_preview_of_a_polygon(client):
    ring = [[51.48, 25.37], [51.485, 25.37], [51.485, 25.374], [51.48, 25.374], [51.48, 25.37]]
    r = client.post(
        "/missions/preview",
        json={
            **BODY,
            "area": {"polygon": {"type": "Polygon", "coordinates": [ring]}},
            "grid": {"rows": 4, "cols": 6},
        },
        headers=AUTH,
    )
    assert r.status_code == 200, r.text
    p = r.json()
    assert p["grid"] == [4, 6] and len(_kinds(p["geojson"], "cell")) == 24
    assert p["origin"] == {"lat": 25.37, "lon": 51.48} and 400 < p["width_m"] < 600
    (area,) = _kinds(p["geojson"], "area")
    lons = [q[0] for q in area["geometry"]["coordinates"][0]]
    lats = [q[1] for q in area["geometry"]["coordinates"][0]]
    assert min(lons) == pytest.approx(51.48, abs=5e-5) and max(lons) == pytest.approx(
        51.485, abs=5e-5
    )
    assert min(lats) == pytest.approx(25.37, abs=5e-5) and max(lats) == pytest.approx(
        25.374, abs=5e-5
    )
    if area["properties"].get("source") == "polygon":  # the scenario carries the polygon itself
        assert area["geometry"]["coordinates"][0] == ring


def test_preview_needs_the_key_and_a_valid_body(client):
    assert client.post("/missions/preview", json=BODY).status_code == 401
    assert (
        client.post(
            "/missions/preview", json=BODY, headers={"Authorization": "Bearer wrong-key-1234"}
        ).status_code
        == 401
    )
    for patch, field in (
        ({"strategic": [{"cell": [7, 1], "demand": 2}]}, "strategic"),
        ({"planner": "no-such-planner"}, "planner"),
        ({"grid": {"rows": 65, "cols": 5}}, "grid.rows"),
        ({"n_vehicles": 0}, "n_vehicles"),
    ):
        r = client.post("/missions/preview", json={**BODY, **patch}, headers=AUTH)
        assert r.status_code == 422, r.text
        assert r.headers["content-type"].startswith("application/problem+json")
        assert r.json()["detail"].startswith(field)
    assert client.get("/missions", headers=AUTH).json()["count"] == 0


def test_one_preview_plans_at_a_time(settings):
    """A second preview while one is planning is a 429 with Retry-After, not a queue."""
    from api.fleet.interface import NullFleet
    from api.main import create_app

    app = create_app(settings, fleet_factory=lambda s: NullFleet())
    body = {
        **BODY,
        "planner": "test-slow-preview",
        "slots": 60,
        "t_max_s": 100_000,
    }  # ~3 s of planning
    with TestClient(app) as c:
        results: list[int] = []

        def one():
            results.append(c.post("/missions/preview", json=body, headers=AUTH).status_code)

        first = threading.Thread(target=one)
        first.start()
        deadline = time.monotonic() + 20
        while not app.state.control._preview_lock.locked() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert app.state.control._preview_lock.locked()
        second = c.post("/missions/preview", json=body, headers=AUTH)
        first.join(timeout=60)
        assert second.status_code == 429 and second.headers["retry-after"] == "1"
        assert results == [200]
        assert c.post("/missions/preview", json=body, headers=AUTH).status_code == 200  # free again


def test_a_preview_and_a_mission_never_plan_at_once_on_one_planner(client):
    """The preview shares the missions' planner cache; planners keep the frame they solve on
    themselves, so two plans on one cached planner run one after the other."""
    body = {**BODY, "planner": "test-probe", "slots": 40, "t_max_s": 100_000}
    codes: list[int] = []
    threads = [
        threading.Thread(
            target=lambda: codes.append(
                client.post("/missions/preview", json=body, headers=AUTH).status_code
            )
        ),
        threading.Thread(
            target=lambda: codes.append(
                client.post("/missions", json={**body, "start": False}, headers=AUTH).status_code
            )
        ),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert sorted(codes) == [200, 201]
    assert ProbePlanner.overlaps == 0
