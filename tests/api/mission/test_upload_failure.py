"""A vehicle whose new mission cannot be uploaded mid-flight is dropped from the swarm, sent
home, and its targets go to the others: a replan says so (the built-in emulator, loopback)."""

from __future__ import annotations

from fastapi.testclient import TestClient

from api.main import create_app
from sim.emulator.types import Fault, LinkDirection
from tests.api.conftest import take_every_replan

AUTH = {"Authorization": "Bearer test-key-0123456789"}  # conftest.API_KEY


def test_a_vehicle_that_refuses_its_upload_is_replanned_around(
    settings_factory, wait_for, monkeypatch
):
    take_every_replan(monkeypatch)  # the join's replan uploads to every vehicle, 2 included
    settings = settings_factory(
        emulate=3, emulator_speedup=10.0, emulator_recharge_s=None, mission_timeout_s=120.0
    )
    with TestClient(create_app(settings), headers=AUTH) as client:
        wait_for("3 vehicles", lambda: client.get("/vehicles").json()["count"] >= 3, timeout_s=20)
        r = client.post("/missions", json={"planner": "greedy", "n_vehicles": 3})
        assert r.status_code == 201, r.text
        mid = r.json()["id"]

        def mission():
            return client.get(f"/missions/{mid}").json()

        wait_for("flying", lambda: mission()["state"] == "flying", timeout_s=30)
        emu = client.app.state.control.emulator
        # vehicle 2 hears nothing from the ground station any more; it still reports
        emu.inject(2, Fault.packet_loss(100.0, direction=LinkDirection.UPLINK))
        new = emu.add_vehicle()  # a join: a replan uploads to every vehicle, 2 included
        new_sysid = int(getattr(new, "sysid", new))

        def replanned_around_2():
            evs = mission()["events"]
            failed = [e for e in evs if e["kind"] == "upload_failed" and e.get("sysid") == 2]
            again = [e for e in evs if e["kind"] == "replanned" and "vehicle 2 left" in e["reason"]]
            return failed and again and evs

        evs = wait_for("the replan around vehicle 2", replanned_around_2, timeout_s=60)
        kinds = [e["kind"] for e in evs]
        assert kinds.index("upload_failed") < max(
            i for i, e in enumerate(evs) if e["kind"] == "replanned"
        )
        again = next(e for e in evs if e["kind"] == "replanned" and "vehicle 2 left" in e["reason"])
        assert 2 not in again["data"]["upload_to"] and new_sysid in again["data"]["upload_to"]
        uav2 = next(u for u in mission()["uavs"] if u["sysid"] == 2)
        assert uav2["state"] == "left"
        client.post(f"/missions/{mid}/abort")
