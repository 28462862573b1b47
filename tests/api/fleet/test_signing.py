"""MAVLink 2 signing end to end: with SWARMPLAN_SIGNING_KEY_FILE the service and its built-in
emulator sign everything and a mission flies; a vehicle that does not sign (or signs with
another key) never appears on the link."""

from __future__ import annotations

import hashlib

from fastapi.testclient import TestClient

from api.config import Settings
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
            "2 signed vehicles",
            lambda: client.get("/vehicles", headers=auth).json()["count"] >= 2,
            timeout_s=10,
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
                    (x := client.get(f"/missions/{mid}", headers=auth).json())["state"]
                    in ("completed", "failed")
                    and x
                ),
                timeout_s=40,
            )
            assert m["state"] == "completed", m["reason"]
            assert sum(u["visits"] for u in m["uavs"]) > 0
            assert client.get("/vehicles", headers=auth).json()["count"] == 2
            gs = app.state.control.fleet.gs
            dropped = gs.stats.unsigned_dropped + gs.stats.forged_dropped
            assert gs.stats.unsigned_dropped > 0 and gs.stats.forged_dropped > 0, gs.stats.to_json()
            assert dropped > 0
        finally:
            for s in strangers:
                s.stop()


def test_serve_with_its_emulator_signs_by_default(tmp_path, settings_factory, wait_for, auth):
    """No key file given: the built-in emulator and the ground station sign with a key made
    beside the database (mode 0600, never in the log); an unsigned stranger is dropped."""
    import logging
    import stat

    from api.fleet.bridge import generated_key_path

    settings = settings_factory(emulate=1, emulator_speedup=20.0, emulator_recharge_s=None)
    assert settings.signing_key_file is None and settings.mavlink_signing == "auto"
    assert Settings(_env_file=None).mavlink_url.startswith("udpin://127.0.0.1:")
    app = create_app(settings)
    records: list[logging.LogRecord] = []

    class Collect(logging.Handler):  # keeps every record, prints nothing
        def emit(self, record: logging.LogRecord) -> None:
            records.append(record)

    handler = Collect()
    root = logging.getLogger()
    level = root.level
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    try:
        with TestClient(app) as client:
            fleet = app.state.control.fleet
            assert fleet.signing_on
            path = generated_key_path(settings)
            assert path.parent == tmp_path and settings.signing_key_file == path
            assert stat.S_IMODE(path.stat().st_mode) == 0o600
            wait_for(
                "the signed vehicle",
                lambda: client.get("/vehicles", headers=auth).json()["count"] >= 1,
                timeout_s=10,
            )
            stranger = EmulatorSwarm(1, base_port=0, gcs_port=fleet.port, home_lat_lon=(25.3, 51.5))
            stranger.start()
            try:
                wait_for(
                    "the unsigned stranger to be dropped",
                    lambda: fleet.gs.stats.unsigned_dropped > 0,
                    timeout_s=10,
                )
                assert client.get("/vehicles", headers=auth).json()["count"] == 1
            finally:
                stranger.stop()
        key_hex = path.read_text().strip()
        assert len(key_hex) == 64
        assert not any(key_hex in r.getMessage() for r in records)
        assert any("signing" in r.getMessage() for r in records)  # the log was seen
    finally:
        root.removeHandler(handler)
        root.setLevel(level)


def test_signing_off_is_the_switch_for_autopilots_without_a_key(settings_factory, wait_for, auth):
    settings = settings_factory(emulate=1, emulator_speedup=20.0, mavlink_signing="off")
    app = create_app(settings)
    with TestClient(app) as client:
        fleet = app.state.control.fleet
        assert not fleet.signing_on and settings.signing_key_file is None
        wait_for(
            "the vehicle",
            lambda: client.get("/vehicles", headers=auth).json()["count"] >= 1,
            timeout_s=10,
        )
