"""REST through the real app (no vehicles): auth, problem+json, the 422 cases, idempotency,
plans and their file exports, OpenAPI."""

from __future__ import annotations

import json

import pytest

AUTH = {"Authorization": "Bearer test-key-0123456789"}  # conftest.API_KEY

PLANNED = {"start": False, "n_vehicles": 4, "planner": "greedy"}


def _create(client, body=None, headers=None):
    return client.post(
        "/missions", json={**PLANNED, **(body or {})}, headers={**AUTH, **(headers or {})}
    )


def test_health_and_openapi(client):
    r = client.get("/health", headers=AUTH)
    assert r.status_code == 200
    h = r.json()
    assert h["status"] == "ok" and h["database"] and "greedy" in h["planners"]
    # without a key: only whether it is up (a load balancer's probe), nothing of the mission
    bare = client.get("/health", headers={"Authorization": ""}).json()
    assert bare["status"] == "ok" and bare["vehicles"] == 0
    assert bare["planners"] is None and bare["home"] is None and bare["link"] is None
    spec = client.get("/openapi.json").json()
    for path in (
        "/missions",
        "/missions/{mission_id}",
        "/missions/{mission_id}/abort",
        "/missions/{mission_id}/plan",
        "/vehicles",
        "/health",
    ):
        assert path in spec["paths"], path


MUTATING = [
    ("post", "/missions"),
    ("post", "/missions/abc/abort"),
    ("post", "/missions/abc/start"),
    ("post", "/missions/preview"),
    ("post", "/vehicles/1/command"),
    ("post", "/vehicles/1/recharge"),
]


@pytest.mark.parametrize(("method", "path"), MUTATING)
@pytest.mark.parametrize("auth", [None, "Bearer wrong-key-123456", "Basic dXNlcjpwdw==", "Bearer "])
def test_mutating_routes_need_a_key(client, method, path, auth):
    headers = {"Authorization": auth or ""}  # "" overrides a client default key
    r = getattr(client, method)(path, json=PLANNED, headers=headers)
    assert r.status_code == 401
    assert r.headers["www-authenticate"].startswith("Bearer")
    assert r.headers["content-type"].startswith("application/problem+json")
    assert r.json()["status"] == 401
    assert client.get("/missions", headers=AUTH).json()["count"] == 0


def test_every_mutating_route_is_covered(client):
    """Every non-GET route of the OpenAPI document is in MUTATING (and so tested for 401)."""
    spec = client.get("/openapi.json", headers=AUTH).json()
    routes = {(m, p) for p, ops in spec["paths"].items() for m in ops if m != "get"}
    covered = {
        (m, p.replace("abc", "{mission_id}").replace("/vehicles/1/", "/vehicles/{sysid}/"))
        for m, p in MUTATING
    }
    assert routes == covered


BAD_BODIES = [
    (
        {"area": {"origin": {"lat": 91.0, "lon": 10.0}, "width_m": 400, "height_m": 400}},
        "area.origin.lat",
    ),
    (
        {"area": {"origin": {"lat": 45.0, "lon": 10.0}, "width_m": 0, "height_m": 400}},
        "area.width_m",
    ),
    ({"area": {"width_m": 400, "height_m": 400, "heading_deg": 400}}, "area.heading_deg"),
    (
        {
            "area": {
                "polygon": {
                    "type": "Polygon",
                    "coordinates": [[[10, 45], [10, 45], [10, 45], [10, 45]]],
                }
            }
        },
        "area.polygon.coordinates",
    ),
    ({"strategic": [{"cell": [7, 1], "demand": 2}]}, "strategic"),
    ({"grid": {"rows": 3, "cols": 3}, "strategic": [{"cell": [1, 3], "demand": 2}]}, "strategic"),
    ({"planner": "no-such-planner"}, "planner"),
    ({"n_vehicles": 0}, "n_vehicles"),
    ({"vehicles": []}, "vehicles"),
    ({"t_max_s": -5}, "t_max_s"),
]


@pytest.mark.parametrize(("patch", "field"), BAD_BODIES)
def test_bad_bodies_are_422_naming_the_field(client, patch, field):
    r = _create(client, patch)
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    p = r.json()
    assert p["status"] == 422 and p["detail"].startswith(field)
    assert any(e["field"] == field for e in p["errors"])
    assert client.get("/missions", headers=AUTH).json()["count"] == 0


def test_create_list_read_plan(client):
    r = _create(client, {"name": "paper"})
    assert r.status_code == 201, r.text
    m = r.json()
    assert m["state"] == "planned" and m["grid"] == [5, 5] and len(m["uavs"]) == 4
    assert r.headers["location"] == f"/missions/{m['id']}"
    assert client.get("/missions", headers=AUTH).json()["count"] == 1
    full = client.get(f"/missions/{m['id']}", headers=AUTH).json()
    assert [e["kind"] for e in full["events"]] == ["planned"]
    assert full["events"][0]["reason"]
    plan = client.get(f"/missions/{m['id']}/plan", headers=AUTH).json()
    assert plan["version"] == 1 and len(plan["plan"]["uavs"]) == 4
    qgc = client.get(f"/missions/{m['id']}/plan", params={"format": "plan", "uav": 2}, headers=AUTH)
    assert qgc.status_code == 200
    doc = json.loads(qgc.text)
    assert doc["fileType"] == "Plan" and doc["mission"]["items"][0]["command"] == 22
    wp = client.get(f"/missions/{m['id']}/plan", params={"format": "waypoints"}, headers=AUTH)
    assert wp.text.startswith("QGC WPL 110")
    bad = client.get(
        f"/missions/{m['id']}/plan", params={"format": "plan", "uav": 99}, headers=AUTH
    )
    assert bad.status_code == 404  # no such file: that UAV is not in the plan
    assert client.get("/missions/nope", headers=AUTH).status_code == 404
    assert (
        client.get("/missions/nope", headers=AUTH)
        .headers["content-type"]
        .startswith("application/problem+json")
    )


def test_polygon_area(client):
    poly = {
        "type": "Polygon",
        "coordinates": [
            [[51.48, 25.37], [51.485, 25.37], [51.485, 25.374], [51.48, 25.374], [51.48, 25.37]]
        ],
    }
    r = _create(client, {"area": {"polygon": poly}})
    assert r.status_code == 201, r.text
    m = r.json()
    assert m["origin"] == {"lat": 25.37, "lon": 51.48}
    assert 400 < m["width_m"] < 600 and 400 < m["height_m"] < 500


def test_idempotency_key(client):
    a = _create(client, headers={"Idempotency-Key": "k-1"})
    b = _create(client, headers={"Idempotency-Key": "k-1"})
    assert a.status_code == 201 and b.status_code == 200
    assert a.json()["id"] == b.json()["id"]
    assert b.headers["idempotent-replayed"] == "true"
    c = _create(client, {"name": "other"}, headers={"Idempotency-Key": "k-1"})
    assert c.status_code == 422
    assert client.get("/missions", headers=AUTH).json()["count"] == 1


def test_start_without_vehicles_is_409_and_abort(client):
    r = client.post("/missions", json={"planner": "greedy"}, headers=AUTH)
    assert r.status_code == 409 and "no vehicle" in r.json()["detail"]
    m = _create(client).json()
    r = client.post(f"/missions/{m['id']}/abort", headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "aborted"
    assert client.post(f"/missions/{m['id']}/abort", headers=AUTH).status_code == 409


def test_test_planner_and_vehicles_empty(client):
    r = _create(client, {"planner": "test-hover"})
    assert r.status_code == 201
    assert client.get("/vehicles", headers=AUTH).json() == {"data": [], "count": 0}


def test_dashboard_served(client):
    r = client.get("/", headers=AUTH)
    assert r.status_code == 200 and "swarmplan" in r.text
    assert client.get("/static/app.js", headers=AUTH).status_code == 200


def test_websocket_streams_events(client):
    with client.websocket_connect("/ws", headers=AUTH) as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["vehicles"] == []
        r = _create(client, {"name": "ws"})
        assert r.status_code == 201
        kinds = []
        for _ in range(5):
            msg = ws.receive_json()
            kinds.append(msg["type"])
            if msg["type"] == "event":
                assert (
                    msg["event"]["kind"] == "planned"
                    and msg["event"]["mission_id"] == r.json()["id"]
                )
                break
        assert "event" in kinds


@pytest.mark.parametrize("rows,cols,n", [(4, 4, 3), (7, 9, 6), (12, 12, 12)])
def test_the_default_planner_plans_every_grid(settings_factory, rows, cols, n):
    """The service's default planner (pomo) plans grids 4x4..12x12 and 3..12 UAVs: no 5x5-only
    policy behind the default."""
    from fastapi.testclient import TestClient

    from api.config import Settings
    from api.fleet.interface import NullFleet
    from api.main import create_app

    assert Settings.model_fields["planner"].default == "pomo"
    s = settings_factory(planner=Settings.model_fields["planner"].default)
    with TestClient(create_app(s, fleet_factory=lambda _: NullFleet())) as c:
        body = {
            "start": False,
            "n_vehicles": n,
            "area": {
                "origin": {"lat": 25.3, "lon": 51.5},
                "width_m": 88.0 * cols,
                "height_m": 88.0 * rows,
            },
            "grid": {"rows": rows, "cols": cols},
            "strategic": [
                {"cell": [1, 1], "demand": 2},
                {"cell": [rows - 2, cols - 2], "demand": 1},
            ],
        }
        r = c.post("/missions", json=body, headers=AUTH)
        assert r.status_code == 201, r.text
        m = r.json()
        assert m["planner"] == "pomo" and m["grid"] == [rows, cols] and len(m["uavs"]) == n


def test_a_post_with_no_body_is_the_papers_mission(client, auth):
    # issue 24: no body was a 422 "body: Field required" although `{}` worked; here no vehicle
    # is on the link, so both answer the same 409 -- and with start false both plan it
    empty, none = (
        client.post("/missions", json={}, headers=auth),
        client.post("/missions", headers=auth),
    )
    assert empty.status_code == none.status_code == 409, none.text
    assert none.json()["type"].endswith("/vehicles-unavailable")
    r = client.post("/missions", json={"start": False}, headers=auth)
    assert r.status_code == 201 and r.json()["grid"] == [5, 5] and len(r.json()["strategic"]) == 3
