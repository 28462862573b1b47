"""The closed loop through the real app and real loopback MAVLink (the built-in emulator):
a whole mission end to end, a join and a leave each replanning within 1 s."""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from api.main import create_app
from tests.api.conftest import AUTH, take_every_replan


@pytest.fixture
def flying_app(settings_factory, wait_for):
    settings = settings_factory(
        emulate=3,
        emulator_speedup=10.0,
        heartbeat_timeout_s=2.0,
        emulator_recharge_s=None,
        mission_timeout_s=60.0,
    )
    app = create_app(settings)
    with TestClient(app, headers=AUTH) as client:  # reads need the key too (issue 12 §6)
        wait_for("3 vehicles", lambda: client.get("/vehicles").json()["count"] >= 3, timeout_s=10)
        yield app, client


def _mission(client, mid):
    return client.get(f"/missions/{mid}").json()


def test_whole_mission_on_the_emulator(flying_app, auth, wait_for):
    app, client = flying_app
    vs = client.get("/vehicles").json()["data"]
    assert [v["sysid"] for v in vs] == [1, 2, 3] and all(v["link_healthy"] for v in vs)
    r = client.post("/missions", json={"planner": "greedy", "n_vehicles": 3}, headers=auth)
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    m = wait_for(
        "the mission to end",
        lambda: (x := _mission(client, mid))["state"] in ("completed", "failed") and x,
        timeout_s=60,
    )
    assert m["state"] == "completed", m["reason"]
    kinds = [e["kind"] for e in m["events"]]
    for k in ("planned", "uploading", "flying", "finished", "completed"):
        assert k in kinds, kinds
    assert m["uploads"] >= 3
    assert m["demand_satisfaction"] > 0.5 and m["coverage"] > 0.5
    assert m["energy_j"] > 0 and m["energy_j"] == pytest.approx(
        m["energy_strategic_j"] + m["energy_non_strategic_j"]
    )
    assert sum(map(sum, m["visits"])) == sum(u["visits"] for u in m["uavs"])
    # the autopilots' MISSION_ITEM_REACHED reach the run as cells, and a visit both the
    # positions and a reached item saw counts once: one visit per waypoint reached
    views = app.state.control.fleet.vehicles()
    for u in m["uavs"]:
        reached = views[u["sysid"]].reached_cells
        assert reached and u["visits"] == len(reached), (u["sysid"], u["visits"], reached)
    for s in m["strategic"]:
        assert s["remaining"] <= s["demand"]
    assert client.get("/health").json()["active_mission"] is None
    qgc = client.get(f"/missions/{mid}/plan", params={"format": "plan", "uav": 1})
    assert qgc.status_code == 200 and '"fileType": "Plan"' in qgc.text


def test_join_and_leave_each_replan_within_a_second(flying_app, auth, wait_for, monkeypatch):
    take_every_replan(monkeypatch)  # the latency of a replan taken, whatever greedy's J
    app, client = flying_app
    emu = app.state.control.emulator
    mid = client.post("/missions", json={"planner": "greedy"}, headers=auth).json()["id"]
    wait_for(
        "visits", lambda: sum(u["visits"] for u in _mission(client, mid)["uavs"]) >= 3, timeout_s=20
    )
    new = emu.add_vehicle()

    def replanned(text):
        m = _mission(client, mid)
        evs = m["events"]
        for k, e in enumerate(evs):
            if e["kind"] == "replanned" and text in e["reason"]:
                up = next(
                    (x for x in evs[k + 1 :] if x["kind"] in ("uploaded", "upload_failed")), None
                )
                return up
        return None

    up = wait_for("the join replan", lambda: replanned(f"vehicle {new} joined"), timeout_s=10)
    assert (
        up["kind"] == "uploaded" and up["data"]["latency_s"] < 1.0 and new in up["data"]["vehicles"]
    )
    m = _mission(client, mid)
    assert any(u["sysid"] == new for u in m["uavs"])
    busy = sorted(
        (u for u in m["uavs"] if u["state"] == "flying" and u["sysid"] != new),
        key=lambda u: u["plan_index"] - u["plan_len"],
    )  # the most work left first
    flying = [u["sysid"] for u in busy]
    assert flying, m["uavs"]
    t_kill = time.monotonic()
    emu.kill(flying[0])
    up = wait_for("the leave replan", lambda: replanned(f"vehicle {flying[0]} left"), timeout_s=15)
    assert up["kind"] == "uploaded" and up["data"]["latency_s"] < 1.0
    assert flying[0] not in up["data"]["vehicles"]
    assert (
        time.monotonic() - t_kill < 2.0 + 1.0 + 2.0
    )  # heartbeat timeout + latency + polling slack
    m = _mission(client, mid)
    assert next(u for u in m["uavs"] if u["sysid"] == flying[0])["state"] == "left"
    assert m["replans"] >= 2
    r = client.post(f"/missions/{mid}/abort", headers=auth)
    assert r.status_code == 200 and r.json()["state"] == "aborted"
    ev = next(e for e in _mission(client, mid)["events"] if e["kind"] == "aborted")
    # each vehicle's acknowledged outcome (issue 12 §2): who confirmed RTL, who did not, why
    outcomes = {o["sysid"]: o for o in ev["data"]["vehicles"]}
    assert set(outcomes) == set(ev["data"]["rtl"]) | {int(s) for s in ev["data"]["unconfirmed"]}
    assert all(outcomes[s]["confirmed"] for s in ev["data"]["rtl"]) and ev["data"]["rtl"]


def test_shutdown_mid_mission_cancels_every_task(settings_factory, wait_for, auth):
    import threading

    settings = settings_factory(emulate=2, emulator_speedup=5.0, emulator_recharge_s=None)
    app = create_app(settings)
    with TestClient(app, headers=AUTH) as client:
        wait_for("2 vehicles", lambda: client.get("/vehicles").json()["count"] >= 2, timeout_s=10)
        mid = client.post("/missions", json={"planner": "greedy"}, headers=auth).json()["id"]
        wait_for(
            "flying",
            lambda: client.get(f"/missions/{mid}").json()["state"] == "flying",
            timeout_s=15,
        )
        control = app.state.control
        emu = control.emulator
    assert len(control.tasks) == 0 and len(control.loops) == 0
    assert not emu.running
    assert control.fleet.gs._tasks == [] and control.fleet.gs._transport is None
    assert not [
        t
        for t in threading.enumerate()
        if t.name.startswith(("swarmplan-db", "swarmplan-emulator"))
    ]
    # the mission is still in the database, flying, ready for a restart to reconcile
    again = create_app(settings_factory(emulate=0, reconcile_timeout_s=0.5))
    with TestClient(again, headers=AUTH) as client:
        m = client.get(f"/missions/{mid}").json()
        assert m["id"] == mid and any(e["kind"] == "flying" for e in m["events"])
