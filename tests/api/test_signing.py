"""MAVLink 2 signing end to end: with SWARMPLAN_SIGNING_KEY_FILE the service and its built-in
emulator sign everything and a mission flies; a vehicle that does not sign (or signs with
another key) never appears on the link."""

from __future__ import annotations

import hashlib

from fastapi.testclient import TestClient

from api.main import create_app

try:
    from sim.emulator import EmulatorSwarm
except ImportError:  # pragma: no cover
    from sim.emulator.swarm import EmulatorSwarm


def test_signed_link_flies_and_drops_strangers(tmp_path, settings_factory, wait_for, auth):
    key_file = tmp_path / "mavlink.key"
    key_file.write_text("correct horse battery staple\n")
    settings = settings_factory(
        emulate=2,
        emulator_speedup=20.0,
        signing_key_file=key_file,
        heartbeat_timeout_s=2.0,
        emulator_recharge_s=None,
    )
    assert settings.signing_key() == hashlib.sha256(b"correct horse battery staple").digest()
    app = create_app(settings)
    with TestClient(app) as client:
        wait_for(
            "2 signed vehicles", lambda: client.get("/vehicles").json()["count"] >= 2, timeout_s=10
        )
        port = app.state.control.fleet.port
        strangers = [
            EmulatorSwarm(1, base_port=0, gcs_port=port, home_lat_lon=(25.3, 51.5)),  # unsigned
            EmulatorSwarm(
                1, base_port=0, gcs_port=port, home_lat_lon=(25.3, 51.5), signing_key=b"x" * 32
            ),  # forged
        ]
        # the strangers reuse sysid 1: were they accepted, vehicle 1 would see two talkers
        for s in strangers:
            s.start()
        try:
            r = client.post("/missions", json={"planner": "greedy", "n_vehicles": 2}, headers=auth)
            assert r.status_code == 201, r.text
            mid = r.json()["id"]
            m = wait_for(
                "the signed mission to end",
                lambda: (
                    (x := client.get(f"/missions/{mid}").json())["state"] in ("completed", "failed")
                    and x
                ),
                timeout_s=40,
            )
            assert m["state"] == "completed", m["reason"]
            assert sum(u["visits"] for u in m["uavs"]) > 0
            assert client.get("/vehicles").json()["count"] == 2
            gs = app.state.control.fleet.gs
            dropped = gs.stats.unsigned_dropped + gs.stats.forged_dropped
            assert gs.stats.unsigned_dropped > 0 and gs.stats.forged_dropped > 0, gs.stats.to_json()
            assert dropped > 0
        finally:
            for s in strangers:
                s.stop()
