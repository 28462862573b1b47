"""GET /missions/{id}/export through the real app (no vehicles): GeoJSON, KML and the zip
bundle parsed back; the polygon kept from the request to the planner; the problems."""

from __future__ import annotations

import io
import json
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest

from mavlink_bridge.formats import from_qgc_plan, from_waypoints
from sim import geo
from sim.config import parse_scenario

AUTH = {"Authorization": "Bearer test-key-0123456789"}  # conftest.API_KEY


@pytest.fixture
def client(client):
    """conftest's client with the key on every request: reads are private by default."""
    client.headers.update(AUTH)
    return client


KML = "{http://www.opengis.net/kml/2.2}"
ORIGIN = geo.GeoOrigin(25.37, 51.48)

#: the hand-drawn L of tests/sim/test_geo.py: the west two columns and the south two rows
L_LOCAL = [(0.0, 0.0), (440.0, 0.0), (440.0, 176.0), (176.0, 176.0), (176.0, 440.0), (0.0, 440.0)]
L_CELLS = np.array([[1, 1, 0, 0, 0]] * 3 + [[1, 1, 1, 1, 1]] * 2, dtype=bool)


def l_ring() -> list[list[float]]:
    xs, ys = np.array(L_LOCAL).T
    lat, lon = geo.local_to_wgs84(xs, ys, origin=ORIGIN)
    ring = [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]
    return ring + [ring[0]]


def _create(client, **body):
    payload = {
        "start": False,
        "n_vehicles": 3,
        "planner": "greedy",
        "area": {"polygon": {"type": "Polygon", "coordinates": [l_ring()]}},
        "strategic": [
            {"cell": [0, 0], "demand": 2},
            {"cell": [4, 4], "demand": 2},
            {"cell": [3, 2], "demand": 1},
        ],
    }
    payload.update(body)
    r = client.post("/missions", json=payload, headers=AUTH)
    assert r.status_code == 201, r.text
    return r.json()


def _plan(client, mid):
    return client.get(f"/missions/{mid}/plan").json()


def test_geojson_holds_cells_area_strategic_and_routes(client):
    m = _create(client)
    r = client.get(f"/missions/{m['id']}/export", params={"format": "geojson"})
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/geo+json")
    assert r.headers["content-disposition"] == f'attachment; filename="mission-{m["id"]}.geojson"'
    gj = r.json()
    assert gj["type"] == "FeatureCollection"
    by_kind: dict[str, list] = {}
    for f in gj["features"]:
        by_kind.setdefault(f["properties"]["kind"], []).append(f)
    # the area is the request's polygon, as sent
    (area,) = by_kind["area"]
    assert area["geometry"]["type"] == "Polygon" and area["properties"]["source"] == "polygon"
    assert area["geometry"]["coordinates"][0] == l_ring()
    # 25 cells, the L's 16 in the area, strategic cells with their demand
    cells = by_kind["cell"]
    assert len(cells) == 25
    in_area = np.zeros((5, 5), dtype=bool)
    for f in cells:
        p = f["properties"]
        in_area[p["row"], p["col"]] = p["in_area"]
        ring = f["geometry"]["coordinates"][0]
        assert len(ring) == 5 and ring[0] == ring[-1]
    assert np.array_equal(in_area, L_CELLS)
    demand = {
        (f["properties"]["row"], f["properties"]["col"]): f["properties"]["demand"]
        for f in cells
        if f["properties"]["strategic"]
    }
    assert demand == {(0, 0): 2, (4, 4): 2, (3, 2): 1}
    assert {(f["properties"]["row"], f["properties"]["col"]) for f in by_kind["strategic"]} == set(
        demand
    )
    # one route per UAV, a LineString of the plan's cell centres, keyed by sysid and slot
    plan = _plan(client, m["id"])
    routes = by_kind["route"]
    assert sorted(f["properties"]["sysid"] for f in routes) == sorted(
        int(k) for k in plan["roster"]
    )
    cells_by_slot = {u["id"]: u["cells"] for u in plan["plan"]["uavs"]}
    origin = geo.GeoOrigin(m["origin"]["lat"], m["origin"]["lon"])
    for f in routes:
        p = f["properties"]
        assert plan["roster"][str(p["sysid"])] == p["slot"]
        assert p["cells"] == cells_by_slot[p["slot"]]
        coords = np.array(f["geometry"]["coordinates"])
        assert f["geometry"]["type"] == "LineString" and len(coords) >= 2
        x, y = geo.wgs84_to_local(coords[:, 1], coords[:, 0], origin=origin)
        cw, ch = m["width_m"] / 5, m["height_m"] / 5
        got = np.stack([5 - 1 - np.floor(y / ch), np.floor(x / cw)], axis=1).astype(int)
        want = np.array(p["cells"]) if len(p["cells"]) > 1 else np.array(p["cells"] * 2)
        assert np.array_equal(got, want)


def test_kml_holds_the_same(client):
    m = _create(client)
    r = client.get(f"/missions/{m['id']}/export", params={"format": "kml"})
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("application/vnd.google-earth.kml+xml")
    assert r.headers["content-disposition"] == f'attachment; filename="mission-{m["id"]}.kml"'
    root = ET.fromstring(r.content)
    assert root.tag == f"{KML}kml"
    folders = {f.findtext(f"{KML}name"): f for f in root.iter(f"{KML}Folder")}
    assert set(folders) == {"Area", "Cells", "Strategic cells", "Routes"}
    area_coords = folders["Area"].find(f".//{KML}coordinates").text.split()
    assert [[float(v) for v in p.split(",")] for p in area_coords] == l_ring()
    cells = folders["Cells"].findall(f"{KML}Placemark")
    assert len(cells) == 25

    def data(pm):
        return {d.get("name"): d.findtext(f"{KML}value") for d in pm.iter(f"{KML}Data")}

    assert sum(data(pm)["in_area"] == "true" for pm in cells) == 16
    assert len(folders["Strategic cells"].findall(f"{KML}Placemark")) == 3
    routes = folders["Routes"].findall(f"{KML}Placemark")
    plan = _plan(client, m["id"])
    assert sorted(int(data(pm)["sysid"]) for pm in routes) == sorted(int(k) for k in plan["roster"])
    for pm in routes:
        line = pm.find(f"{KML}LineString")
        assert line.findtext(f"{KML}altitudeMode") == "relativeToGround"
        pts = line.findtext(f"{KML}coordinates").split()
        assert len(pts) >= 2 and all(len(p.split(",")) == 3 for p in pts)


def test_bundle_has_a_plan_and_waypoints_per_uav_with_the_area_as_geofence(client):
    m = _create(client)
    r = client.get(f"/missions/{m['id']}/export", params={"format": "bundle"})
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/zip"
    assert r.headers["content-disposition"] == f'attachment; filename="mission-{m["id"]}.zip"'
    z = zipfile.ZipFile(io.BytesIO(r.content))
    assert z.testzip() is None
    names = set(z.namelist())
    sysids = sorted(int(k) for k in _plan(client, m["id"])["roster"])
    for s in sysids:
        assert f"qgc/uav-{s}.plan" in names and f"mission-planner/uav-{s}.waypoints" in names
    assert {"manifest.json", "mission.geojson", "mission.kml", "plan.json"} <= names
    manifest = json.loads(z.read("manifest.json"))
    assert sorted(u["sysid"] for u in manifest["uavs"]) == sysids
    assert set(manifest["files"]) == names
    fence_want = [[lat, lon] for lon, lat in l_ring()[:-1]]  # QGC: [lat, lon], not closed
    for s in sysids:
        doc = json.loads(z.read(f"qgc/uav-{s}.plan"))
        (poly,) = doc["geoFence"]["polygons"]
        assert poly["inclusion"] is True and poly["polygon"] == fence_want
        mf = from_qgc_plan(doc)
        assert mf.geofence == (tuple(tuple(p) for p in fence_want),)
        wp = from_waypoints(z.read(f"mission-planner/uav-{s}.waypoints").decode(), firmware="px4")
        assert [it.command for it in wp.items] == [it.command for it in mf.items]
    gj = json.loads(z.read("mission.geojson"))
    assert sum(f["properties"]["kind"] == "cell" for f in gj["features"]) == 25
    ET.fromstring(z.read("mission.kml"))
    # the same mission gives the same bytes (fixed entry dates)
    again = client.get(f"/missions/{m['id']}/export", params={"format": "bundle"})
    assert again.content == r.content


def test_default_area_exports_the_grid_rectangle(client):
    r = client.post(
        "/missions", json={"start": False, "n_vehicles": 2, "planner": "greedy"}, headers=AUTH
    )
    assert r.status_code == 201, r.text
    m = r.json()
    gj = client.get(f"/missions/{m['id']}/export", params={"format": "geojson"}).json()
    (area,) = [f for f in gj["features"] if f["properties"]["kind"] == "area"]
    assert area["properties"]["source"] == "grid"
    ring = area["geometry"]["coordinates"][0]
    assert ring[0] == ring[-1] and len(ring) == 5
    assert ring[0] == pytest.approx([m["origin"]["lon"], m["origin"]["lat"]], abs=1e-12)
    assert all(
        f["properties"]["in_area"] for f in gj["features"] if f["properties"]["kind"] == "cell"
    )
    z = zipfile.ZipFile(
        io.BytesIO(client.get(f"/missions/{m['id']}/export").content)
    )  # bundle by default
    doc = json.loads(z.read("qgc/uav-1.plan"))
    assert len(doc["geoFence"]["polygons"][0]["polygon"]) == 4


def test_export_problems(client):
    m = _create(client)
    r = client.get(f"/missions/{m['id']}/export", params={"format": "shapefile"})
    assert r.status_code == 422
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert "format" in body["detail"]
    assert any(e["field"] == "format" for e in body["errors"])
    assert all(choice in r.text for choice in ("geojson", "kml", "bundle"))
    r = client.get("/missions/nope/export", params={"format": "geojson"})
    assert r.status_code == 404 and r.headers["content-type"].startswith("application/problem+json")
    r = client.get(f"/missions/{m['id']}/export", params={"format": "kml", "version": 9})
    assert r.status_code == 404


def test_polygon_problems_are_422_naming_the_field(client):
    # a strategic cell in the L's cut-away corner is no-fly: refused before planning
    r = client.post(
        "/missions",
        headers=AUTH,
        json={
            "start": False,
            "n_vehicles": 2,
            "planner": "greedy",
            "area": {"polygon": {"type": "Polygon", "coordinates": [l_ring()]}},
            "strategic": [{"cell": [0, 4], "demand": 1}],
        },
    )
    assert r.status_code == 422, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert "strategic.0.cell" in r.json()["detail"] and "outside area.polygon" in r.json()["detail"]
    hole = [[51.481, 25.371], [51.482, 25.371], [51.482, 25.372], [51.481, 25.371]]
    r = client.post(
        "/missions",
        headers=AUTH,
        json={
            "start": False,
            "area": {"polygon": {"type": "Polygon", "coordinates": [l_ring(), hole]}},
        },
    )
    assert r.status_code == 422 and "holes" in r.text


def test_the_polygon_reaches_the_scenario(client):
    m = _create(client)
    from sqlmodel import Session

    from api.store.models import Mission

    with Session(client.app.state.engine) as s:
        sc = parse_scenario(s.get(Mission, m["id"]).scenario)
    assert sc.area.polygon is not None and sc.area.origin is not None
    assert np.array_equal(geo.cells_in_area(sc).reshape(5, 5), L_CELLS)
    assert (sc.area.origin.lat, sc.area.origin.lon) == (m["origin"]["lat"], m["origin"]["lon"])
    # and the mission says so: the ring and which cells fly
    assert m["area_polygon"] == l_ring()
    assert np.array_equal(np.array(m["in_area"]), L_CELLS)
    plain = client.post(
        "/missions", json={"start": False, "n_vehicles": 2, "planner": "greedy"}, headers=AUTH
    ).json()
    assert plain["area_polygon"] is None and np.array(plain["in_area"]).all()


@pytest.mark.parametrize("planner", ["greedy", "lawnmower", "pomo"])
def test_a_planner_never_enters_a_cell_outside_the_polygon(client, planner):
    m = _create(client, planner=planner)
    plan = _plan(client, m["id"])["plan"]
    visited = {tuple(c) for u in plan["uavs"] for c in u["cells"]}
    assert len(visited) > len(plan["uavs"]), "the UAVs must move for the test to mean anything"
    assert all(L_CELLS[r, c] for r, c in visited), sorted(visited)


def test_openapi_documents_the_export(client):
    spec = client.get("/openapi.json").json()
    op = spec["paths"]["/missions/{mission_id}/export"]["get"]
    (fmt,) = [p for p in op["parameters"] if p["name"] == "format"]
    schema = fmt["schema"]
    if "$ref" in schema:
        schema = spec["components"]["schemas"][schema["$ref"].rsplit("/", 1)[1]]
    assert schema["enum"] == ["geojson", "kml", "bundle"]
    assert {
        "application/geo+json",
        "application/vnd.google-earth.kml+xml",
        "application/zip",
    } <= set(op["responses"]["200"]["content"])
