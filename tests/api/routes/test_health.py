"""``GET /health`` reports a database that stops answering (``degraded``, still a 200), and
its recovery on the next request; a good probe is reused for at most ``DB_PROBE_TTL_S``."""

from __future__ import annotations

from sqlalchemy import create_engine

from api.routes import health as health_route
from tests.api.conftest import AUTH


def test_a_failing_database_is_degraded_and_a_recovery_shows_at_once(client, tmp_path):
    app = client.app
    good = app.state.engine
    assert client.get("/health", headers=AUTH).json()["database"] is True
    # a database that cannot be opened (its folder does not exist)
    broken = create_engine(f"sqlite:///{tmp_path}/no/such/dir/x.db")
    app.state.engine = broken
    try:
        app.state.db_probe_ok_at -= health_route.DB_PROBE_TTL_S + 1.0  # the TTL has passed
        r = client.get("/health", headers=AUTH)
        assert r.status_code == 200
        assert r.json()["database"] is False and r.json()["status"] == "degraded"
        r = client.get("/health", headers=AUTH)  # a failed probe is not kept: asked again
        assert r.json()["database"] is False
    finally:
        app.state.engine = good
        broken.dispose()
    r = client.get("/health", headers=AUTH)
    assert r.json()["database"] is True and r.json()["status"] == "ok"


def test_a_good_probe_is_reused_within_its_ttl(client, monkeypatch):
    calls = []
    real = health_route.Session

    def counting(engine):
        calls.append(engine)
        return real(engine)

    monkeypatch.setattr(health_route, "Session", counting)
    monkeypatch.setattr(health_route, "DB_PROBE_TTL_S", 3600.0)  # no clock in the test
    client.app.state.db_probe_ok_at = -1e9
    for _ in range(5):
        assert client.get("/health", headers=AUTH).json()["database"] is True
    assert len(calls) == 1
    monkeypatch.setattr(health_route, "DB_PROBE_TTL_S", 0.0)
    for _ in range(3):
        assert client.get("/health", headers=AUTH).json()["database"] is True
    assert len(calls) == 4
