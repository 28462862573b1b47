"""``GET /metrics`` (Prometheus text) and the link counters behind it, with the built-in
emulator on loopback: per-vehicle datagrams and messages grow, garbage from a stranger is
counted as the link's, and each app has its own registry."""

from __future__ import annotations

import socket

from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from api.config import Settings
from api.main import create_app
from api.routes.metrics import link_counters


def _samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    out = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_metrics_in_prometheus_text(tmp_path, settings_factory, wait_for, auth):
    settings = settings_factory(emulate=2, emulator_speedup=10.0, emulator_recharge_s=None)
    app = create_app(settings)
    with TestClient(app) as client:
        assert client.get("/metrics").status_code == 401
        wait_for(
            "2 vehicles",
            lambda: client.get("/vehicles", headers=auth).json()["count"] >= 2,
            timeout_s=10,
        )
        fleet = app.state.control.fleet
        wait_for(
            "each vehicle's datagrams and messages counted",
            lambda: all(
                link_counters(fleet)["vehicles"].get(i, {}).get(k, 0) > 0
                for i in (1, 2)
                for k in ("datagrams", "messages")
            ),
            timeout_s=10,
        )
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for _ in range(100):
                s.sendto(b"\xfd\x05garbage!", ("127.0.0.1", fleet.port))
        finally:
            s.close()
        wait_for(
            "the garbage counted",
            lambda: link_counters(fleet)["link"]["stranger_datagrams"] >= 100,
            timeout_s=10,
        )
        r = client.get("/metrics", headers=auth)
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
        m = _samples(r.text)
        for sysid in ("1", "2"):
            assert m[("swarmplan_vehicle_datagrams_total", (("sysid", sysid),))] > 0
            assert m[("swarmplan_vehicle_messages_total", (("sysid", sysid),))] > 0
            assert m[("swarmplan_vehicle_parse_errors_total", (("sysid", sysid),))] == 0
        assert m[("swarmplan_link_dropped_total", (("reason", "stranger_datagram"),))] >= 100
        assert m[("swarmplan_link_parse_errors_total", ())] >= 100
        assert m[("swarmplan_link_signing", ())] == 1.0  # the built-in emulator: signed
        c = link_counters(fleet)
        assert set(c["vehicles"]) == {1, 2} and c["signing"] is True
        assert set(c["vehicles"][1]) >= {
            "datagrams",
            "messages",
            "parse_errors",
            "bad_signatures",
            "dropped",
            "lost",
        }
        # a second app in the same process has its own registry: no duplicate-metric error
        from api.fleet.interface import NullFleet

        other = Settings(
            _env_file=None,
            database_url=f"sqlite:///{tmp_path / 'other.db'}",
            api_keys=[auth["Authorization"].split()[1]],
            mavlink_url="udpin://127.0.0.1:0",
        )
        app2 = create_app(other, fleet_factory=lambda s: NullFleet())
        with TestClient(app2) as c2:
            r2 = c2.get("/metrics", headers=auth)
            assert r2.status_code == 200
            assert "swarmplan_vehicle_datagrams_total{" not in r2.text
