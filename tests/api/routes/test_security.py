"""The door of the service (issue 12 §3, §4, §6): the key before the body, the body cap, the
planning size cap, private reads, the WebSocket's key, security headers, /docs without a CDN,
CORS off by default, secrets never echoed or logged, bounded integers, known 5xx inputs."""

from __future__ import annotations

import asyncio
import base64
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect

from api.config import Settings
from api.fleet.interface import NullFleet
from api.main import create_app
from planner.base import Planner, register_planner
from tests.api.conftest import API_KEY, AUTH, make_settings

PLANNED = {"start": False, "n_vehicles": 4, "planner": "greedy"}


def _app(settings: Settings):
    return create_app(settings, fleet_factory=lambda _: NullFleet())


# ------------------------------------------------------------------ key before body, body cap
def _asgi_post(app, *, headers: list[tuple[bytes, bytes]], chunks: list[bytes] | None = None):
    """POST /missions straight into the ASGI app; returns (status, body, receive calls)."""
    calls = 0
    chunk_iter = iter(chunks or [b"x" * 65_536] * 10_000)  # 655 MB if read whole

    async def receive():
        nonlocal calls
        calls += 1
        chunk = next(chunk_iter, None)
        return {"type": "http.request", "body": chunk or b"", "more_body": chunk is not None}

    out: dict = {"body": b""}

    async def send(message):
        if message["type"] == "http.response.start":
            out["status"] = message["status"]
            out["headers"] = dict(message["headers"])
        elif message["type"] == "http.response.body":
            out["body"] += message.get("body", b"")

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/missions",
        "raw_path": b"/missions",
        "query_string": b"",
        "root_path": "",
        "headers": [(b"host", b"testserver"), *headers],
        "client": ("127.0.0.1", 5000),
        "server": ("testserver", 80),
    }
    asyncio.run(app(scope, receive, send))
    return out["status"], out["body"], calls, out["headers"]


def test_no_key_is_a_401_before_a_byte_of_the_body(settings):
    """A body of 655 MB without a key: 401 and the body is never read (today: parsed first)."""
    app = _app(settings)
    for auth in ([], [(b"authorization", b"Bearer wrong-key-123456")]):
        status, body, calls, headers = _asgi_post(
            app, headers=[(b"content-type", b"application/json"), *auth]
        )
        assert status == 401 and calls == 0, (status, calls)
        assert b"Authorization: Bearer KEY" in body or b"not valid" in body
        assert headers[b"www-authenticate"].startswith(b"Bearer")


def test_body_over_the_cap_is_a_413_without_reading_it_whole(settings_factory):
    app = _app(settings_factory(max_body_bytes=1_048_576))
    key = [(b"authorization", f"Bearer {API_KEY}".encode())]
    # a Content-Length over the cap: refused before reading
    status, body, calls, _ = _asgi_post(app, headers=[*key, (b"content-length", b"52000000")])
    assert status == 413 and calls == 0 and b"SWARMPLAN_MAX_BODY_BYTES" in body
    # chunked (no Content-Length): counted as it streams, cut at the first chunk past 1 MiB
    status, body, calls, _ = _asgi_post(app, headers=key)
    assert status == 413 and calls == 1_048_576 // 65_536 + 1, calls
    # a lying Content-Length (small) with a large body: still cut
    status, _, calls, _ = _asgi_post(app, headers=[*key, (b"content-length", b"10")])
    assert status == 413 and calls == 17


def test_body_cap_over_http(client):
    big = b'{"name": "' + b"x" * 1_100_000 + b'"}'
    r = client.post("/missions", content=big, headers={**AUTH, "Content-Type": "application/json"})
    assert r.status_code == 413 and r.headers["content-type"].startswith("application/problem")
    assert client.get("/missions", headers=AUTH).json()["count"] == 0
    assert client.post("/missions", json=PLANNED, headers=AUTH).status_code == 201


# ------------------------------------------------------------------ planning size cap
@pytest.mark.parametrize("path", ["/missions", "/missions/preview"])
def test_a_mission_over_the_size_cap_is_a_422_at_once(client, path):
    """64x64 cells x 24 slots x 4 UAVs with exact (today: 24 GB and the kernel's kill): a 422
    naming the grid, the product and the cap, before any planning; nothing stored."""
    body = {**PLANNED, "planner": "exact", "grid": {"rows": 64, "cols": 64}, "strategic": []}
    t0 = time.monotonic()
    r = client.post(path, json=body, headers=AUTH)
    elapsed_s = time.monotonic() - t0
    assert r.status_code == 422, r.text
    p = r.json()
    assert p["detail"].startswith("grid:") and "SWARMPLAN_MAX_PLAN_SIZE" in p["detail"]
    assert p["plan_size"] == 64 * 64 * 24 * 4 and p["max_plan_size"] == 50_000
    assert p["errors"][0]["field"] == "grid"
    assert elapsed_s < 5.0, elapsed_s  # exact alone would take its minute
    assert client.get("/missions", headers=AUTH).json()["count"] == 0


def test_the_size_cap_is_a_setting(settings_factory):
    with TestClient(_app(settings_factory(max_plan_size=2_400))) as c:
        assert c.post("/missions", json=PLANNED, headers=AUTH).status_code == 201  # 25x24x4
        r = c.post("/missions", json={**PLANNED, "n_vehicles": 5}, headers=AUTH)
        assert r.status_code == 422 and "3,000 > 2,400" in r.json()["detail"]


# ------------------------------------------------------------------ private reads
READS = [
    "/missions",
    "/missions/{id}",
    "/missions/{id}/plan",
    "/missions/{id}/export?format=geojson",
    "/vehicles",
    "/dashboard/config",
]


def test_reads_need_a_key_by_default(client):
    mid = client.post("/missions", json=PLANNED, headers=AUTH).json()["id"]
    for path in READS:
        url = path.replace("{id}", mid)
        for auth in ({}, {"Authorization": "Bearer wrong-key-123456"}):
            r = client.get(url, headers={"Authorization": "", **auth})
            assert r.status_code == 401, (url, auth, r.status_code)
            assert r.headers["www-authenticate"].startswith("Bearer")
            assert set(r.json()) <= {"type", "title", "status", "detail", "instance"}
        assert client.get(url, headers=AUTH).status_code == 200, url
    # /health without a key: up or not, nothing of the mission, the link or home
    bare = client.get("/health", headers={"Authorization": ""}).json()
    assert bare["status"] == "ok" and bare["home"] is None and bare["active_mission"] is None
    assert client.get("/health", headers=AUTH).json()["home"] is not None


def test_public_reads_setting(settings_factory):
    with TestClient(_app(settings_factory(public_reads=True))) as c:
        mid = c.post("/missions", json=PLANNED, headers=AUTH).json()["id"]
        for path in READS:
            assert (
                c.get(path.replace("{id}", mid), headers={"Authorization": ""}).status_code == 200
            )
        assert c.get("/health", headers={"Authorization": ""}).json()["planners"]
        with c.websocket_connect("/ws", headers={"Authorization": ""}) as ws:
            assert ws.receive_json()["type"] == "hello"
        # changes still need the key
        assert c.post("/missions", json=PLANNED, headers={"Authorization": ""}).status_code == 401


def test_the_websocket_needs_a_key(client):
    with pytest.raises(WebSocketDisconnect) as e:
        with client.websocket_connect("/ws", headers={"Authorization": ""}) as ws:
            ws.receive_json()
    assert e.value.code == 1008
    with pytest.raises(WebSocketDisconnect):
        bad = base64.urlsafe_b64encode(b"wrong-key-123456").decode().rstrip("=")
        with client.websocket_connect(
            "/ws", headers={"Authorization": ""}, subprotocols=["swarmplan", f"swarmplan.key.{bad}"]
        ) as ws:
            ws.receive_json()
    with client.websocket_connect("/ws", headers=AUTH) as ws:
        assert ws.receive_json()["type"] == "hello"
    # a browser's way: the key as a subprotocol (it cannot set Authorization on a WebSocket)
    enc = base64.urlsafe_b64encode(API_KEY.encode()).decode().rstrip("=")
    with client.websocket_connect(
        "/ws", headers={"Authorization": ""}, subprotocols=["swarmplan", f"swarmplan.key.{enc}"]
    ) as ws:
        assert ws.accepted_subprotocol == "swarmplan"
        assert ws.receive_json()["type"] == "hello"


# ------------------------------------------------------------------ headers, docs, CORS
def test_security_headers_on_every_answer(client):
    mid = client.post("/missions", json=PLANNED, headers=AUTH).json()["id"]
    answers = [
        client.get("/", headers=AUTH),
        client.get("/static/app.js"),
        client.get("/docs"),
        client.get("/openapi.json"),
        client.get("/health"),
        client.get(f"/missions/{mid}", headers=AUTH),
        client.get("/missions", headers={"Authorization": ""}),  # 401
        client.get("/missions/nope", headers=AUTH),  # 404
        client.post("/missions", json={"slots": 0}, headers=AUTH),  # 422
        client.put("/missions", headers=AUTH),  # 405
        client.get("/no-such-page"),  # 404 of the router
    ]
    for r in answers:
        h = r.headers
        assert h["x-frame-options"] == "DENY", r.url
        assert h["x-content-type-options"] == "nosniff", r.url
        csp = h["content-security-policy"]
        assert "script-src 'self'" in csp and "frame-ancestors 'none'" in csp, r.url
        assert "unsafe-inline" not in csp and "unsafe-eval" not in csp
        assert "access-control-allow-origin" not in h  # CORS off unless configured
    assert client.put("/missions", headers=AUTH).headers["allow"] == "GET, POST"


def test_tiles_origin_is_allowed_for_images_only(settings_factory):
    s = settings_factory(tiles_url="https://tiles.example/{z}/{x}/{y}.png")
    with TestClient(_app(s)) as c:
        csp = c.get("/").headers["content-security-policy"]
    assert "img-src 'self' data: blob: https://tiles.example" in csp
    assert "script-src 'self';" in csp and "connect-src 'self';" in csp


def test_docs_without_a_cdn(client, tmp_path):
    page = client.get("/docs")
    assert page.status_code == 200
    assert (
        "http://" not in page.text and "https://" not in page.text and "<script>" not in page.text
    )
    for asset in (
        "/static/vendor/swagger_ui/swagger-ui-bundle.js",
        "/static/vendor/swagger_ui/swagger-ui.css",
        "/static/vendor/swagger_ui/LICENSE",
        "/static/docs.js",
    ):
        assert client.get(asset).status_code == 200, asset
    assert "validatorUrl: null" in client.get("/static/docs.js").text
    assert client.get("/redoc").status_code == 404  # redoc would load from a CDN
    with TestClient(_app(make_settings(f"sqlite:///{tmp_path / 'o.db'}", docs=False))) as c:
        assert c.get("/docs").status_code == 404


def test_cors_only_when_configured(client, tmp_path):
    pre = {"Origin": "https://ops.example", "Access-Control-Request-Method": "POST"}
    r = client.options("/missions", headers=pre)
    assert "access-control-allow-origin" not in r.headers
    s = make_settings(f"sqlite:///{tmp_path / 'o.db'}", cors_origins="https://ops.example")
    assert s.cors_origins == ["https://ops.example"]
    with TestClient(_app(s)) as c:
        r = c.options(
            "/missions", headers={**pre, "Access-Control-Request-Headers": "authorization"}
        )
        assert r.status_code == 200
        assert r.headers["access-control-allow-origin"] == "https://ops.example"
        other = c.get("/health", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in other.headers
    with pytest.raises(ValidationError) as e:
        Settings(cors_origins="ops.example", _env_file=None)
    assert "SWARMPLAN_CORS_ORIGINS" in str(e.value)


# ------------------------------------------------------------------ secrets
def test_config_errors_never_echo_keys():
    from api.cli.preflight import validation_problems

    secret = "s3cret-key-number-one"
    with pytest.raises(ValidationError) as e:
        Settings(api_keys=f"{secret},short", _env_file=None)
    assert secret not in str(e.value) and "short" not in str(e.value)
    assert "SWARMPLAN_API_KEYS" in str(e.value)
    lines = validation_problems(e.value, {})
    assert lines and all(secret not in line and "short" not in line for line in lines)
    with pytest.raises(ValidationError) as e:
        Settings(database_url=123, port=70000, _env_file=None)
    lines = validation_problems(e.value, {"port": 70000})
    assert any("--port: 70000 is outside 0..65535" in line for line in lines), lines


def test_database_password_is_hidden_in_problems():
    from api.cli.preflight import redacted

    shown = redacted("database_url", "postgresql+psycopg://bob:hunter22@db/swarm")
    assert "hunter22" not in shown and "bob" in shown
    assert redacted("api_keys", ["abcdefgh12"]) == "<hidden>"


def test_the_generated_key_is_never_logged(tmp_path, caplog):
    s = make_settings(f"sqlite:///{tmp_path / 'g.db'}", api_keys=[])
    app = _app(s)
    key = app.state.generated_api_key
    assert key and s.api_keys == [key]
    with caplog.at_level(logging.DEBUG):
        with TestClient(app) as c:
            assert c.get("/missions", headers={"Authorization": f"Bearer {key}"}).status_code == 200
    assert "generated key" in caplog.text  # it says there is one ...
    assert key not in caplog.text  # ... but not what it is


# ------------------------------------------------------------------ known 5xx inputs
@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"offset": 2**63}, "offset"),
        ({"offset": -1}, "offset"),
        ({"limit": 501}, "limit"),
        ({"limit": 0}, "limit"),
        ({"state": "sleeping"}, "state"),
    ],
)
@pytest.mark.both_databases
def test_list_parameters_are_bounded(client, params, field):
    r = client.get("/missions", params=params, headers=AUTH)
    assert r.status_code == 422 and r.json()["detail"].startswith(field), r.text


def test_pagination(client):
    ids = [client.post("/missions", json=PLANNED, headers=AUTH).json()["id"] for _ in range(3)]
    page = client.get("/missions", params={"limit": 2}, headers=AUTH).json()
    assert page["count"] == 3 and [m["id"] for m in page["data"]] == ids[::-1][:2]
    rest = client.get("/missions", params={"limit": 2, "offset": 2}, headers=AUTH).json()
    assert [m["id"] for m in rest["data"]] == ids[:1]
    spec = client.get("/openapi.json").json()
    limit = next(p for p in spec["paths"]["/missions"]["get"]["parameters"] if p["name"] == "limit")
    assert limit["schema"]["default"] == 50 and limit["schema"]["maximum"] == 500


@pytest.mark.both_databases
def test_version_is_bounded(client):
    mid = client.post("/missions", json=PLANNED, headers=AUTH).json()["id"]
    for path in (f"/missions/{mid}/plan", f"/missions/{mid}/export"):
        r = client.get(path, params={"version": 2**63}, headers=AUTH)
        assert r.status_code == 422 and r.json()["detail"].startswith("version"), r.text


BAD_AREAS = [
    ({"origin": {"lat": 25.3, "lon": 51.5}, "width_m": 5e-324, "height_m": 440}, "area.width_m"),
    (
        {
            "polygon": {
                "type": "Polygon",
                "coordinates": [[[-180, -90], [180, -90], [180, 90], [-180, 90], [-180, -90]]],
            }
        },
        "area",
    ),
]


@pytest.mark.parametrize(("area", "field"), BAD_AREAS)
@pytest.mark.parametrize("path", ["/missions", "/missions/preview"])
def test_degenerate_areas_are_422(client, area, field, path):
    r = client.post(path, json={**PLANNED, "area": area}, headers=AUTH)
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith(field), r.text


@pytest.mark.both_databases
def test_strings_are_not_numbers_and_names_are_printable(client):
    for patch, field in (
        ({"slots": "24"}, "slots"),
        ({"start": 0}, "start"),
        ({"name": "a\x00b"}, "name"),
        ({"vehicles": [0]}, "vehicles.0"),
    ):
        r = client.post("/missions", json={**PLANNED, **patch}, headers=AUTH)
        assert r.status_code == 422 and r.json()["detail"].startswith(field), (patch, r.text)
    r = client.post("/missions", json=PLANNED, headers={**AUTH, "Idempotency-Key": "a b"})
    assert r.status_code == 422


def test_a_learned_policy_on_another_grid_is_a_422(client):
    """meta's policy was trained on 5x5: on 6x6 it refuses (PolicyError, today a 500)."""
    body = {**PLANNED, "planner": "meta", "grid": {"rows": 6, "cols": 6}}
    r = client.post("/missions", json=body, headers=AUTH)
    assert r.status_code == 422, r.text
    assert r.json()["detail"].startswith("planner:") and "5x5" in r.json()["detail"]


# ------------------------------------------------------------------ one Idempotency-Key, at once
_SLOW_S = 0.5
_slow_calls = 0
_slow_lock = threading.Lock()


@register_planner("test-slow-security")
class SlowHoverPlanner(Planner):
    """Hovers after sleeping: concurrent requests overlap inside the planning (tests only)."""

    def actions(self, core):  # noqa: D102
        global _slow_calls
        with _slow_lock:
            _slow_calls += 1
        time.sleep(_SLOW_S / 8)
        return np.zeros((core.B, core.U), dtype=np.int64)


@pytest.mark.both_databases
def test_concurrent_posts_with_one_key_make_one_mission(client):
    """Four POSTs with one Idempotency-Key at once: one 201, the others replays (200) or 409,
    never a 500, and exactly one mission stored (today: IntegrityError, 500)."""
    body = {**PLANNED, "planner": "test-slow-security"}
    headers = {**AUTH, "Idempotency-Key": "race-1"}
    barrier = threading.Barrier(4)

    def post(_):
        barrier.wait(timeout=30)
        return client.post("/missions", json=body, headers=headers)

    with ThreadPoolExecutor(4) as pool:
        answers = list(pool.map(post, range(4)))
    codes = sorted(r.status_code for r in answers)
    assert codes.count(201) == 1 and set(codes) <= {200, 201, 409}, codes
    ids = {r.json()["id"] for r in answers if r.status_code in (200, 201)}
    assert len(ids) == 1
    assert all(
        r.headers.get("idempotent-replayed") == "true" for r in answers if r.status_code == 200
    )
    assert client.get("/missions", headers=AUTH).json()["count"] == 1
    assert _slow_calls >= 2  # the requests did overlap in the planning
