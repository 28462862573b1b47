"""GET /dashboard/config and SWARMPLAN_TILES_URL: none by default (offline field use), a bad
template refused with one line naming the variable, a good one handed to the page; the vendored
Leaflet is served by the service itself."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from api.config import Settings
from api.fleet.interface import NullFleet
from api.main import create_app

AUTH = {"Authorization": "Bearer test-key-0123456789"}  # conftest.API_KEY


def test_config_without_tiles(client):
    assert client.get("/dashboard/config").status_code == 401  # a read: it needs the key
    r = client.get("/dashboard/config", headers=AUTH)
    assert r.status_code == 200
    c = r.json()
    assert c["tiles_url"] is None and c["home"] == {"lat": 25.3, "lon": 51.5}
    assert c["planner"] == "greedy" and "pomo" in c["planners"] and c["firmware"] == "px4"
    for path in (
        "/static/vendor/leaflet/leaflet.js",
        "/static/vendor/leaflet/leaflet.css",
        "/static/vendor/leaflet/LICENSE",
        "/static/vendor/leaflet/images/layers.png",
    ):
        assert client.get(path).status_code == 200, path
    page = client.get("/").text
    assert "/static/vendor/leaflet/leaflet.js" in page
    assert "http://" not in page and "https://" not in page  # nothing loaded from elsewhere


def test_tiles_setting(settings_factory):
    s = settings_factory(tiles_url="https://tiles.example/{z}/{x}/{y}.png")
    with TestClient(create_app(s, fleet_factory=lambda _: NullFleet())) as c:
        assert (
            c.get("/dashboard/config", headers=AUTH).json()["tiles_url"]
            == "https://tiles.example/{z}/{x}/{y}.png"
        )
    assert Settings(tiles_url="  ", _env_file=None).tiles_url is None
    for bad, word in (
        ("tiles.example/{z}/{x}/{y}.png", "http(s)://"),
        ("https://tiles.example/{z}/{x}.png", "{y}"),
    ):
        with pytest.raises(ValidationError) as e:
            Settings(tiles_url=bad, _env_file=None)
        assert "SWARMPLAN_TILES_URL" in str(e.value) and word in str(e.value)
