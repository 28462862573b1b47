"""Flying real autopilots safely, through the real app and the built-in emulator over loopback,
against both firmware personalities: arming waits for readiness, every vehicle ends on the
ground before a mission is completed, and a swarm that changes mid-flight serves the same
demand on ArduPilot-like vehicles as on PX4-like ones."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from api.main import create_app

FIRMWARES = ["px4", "ardupilot"]


def _mission(client, mid):
    return client.get(f"/missions/{mid}").json()


def _with_event(client, mid, kind):
    m = _mission(client, mid)
    return m if any(e["kind"] == kind for e in m["events"]) else None


def _ended(client, mid):
    m = _mission(client, mid)
    return m if m["state"] in ("completed", "failed", "aborted") else None


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_a_mission_posted_before_the_vehicles_are_ready_waits_for_them(
    settings_factory, auth, wait_for, firmware, monkeypatch
):
    # 40 simulated seconds at speedup 10: the estimator is ready about 4 s after boot
    monkeypatch.setattr("api.fleet.bridge.EMULATOR_ESTIMATOR_READY_S", 40.0)
    settings = settings_factory(
        emulate=2,
        emulator_speedup=10.0,
        firmware=firmware,
        emulator_recharge_s=None,
        mission_timeout_s=120.0,
    )
    with TestClient(create_app(settings), headers=auth) as client:  # reads need the key too
        vs = wait_for(
            "2 vehicles",
            lambda: (d := client.get("/vehicles").json())["count"] >= 2 and d["data"],
            timeout_s=10,
        )
        assert all(not v["ready"] and v["not_ready_reason"] for v in vs), vs
        assert all(not v["position_estimated"] and v["lat"] is None for v in vs), vs
        r = client.post("/missions", json={"planner": "greedy", "n_vehicles": 2}, headers=auth)
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        m = wait_for(
            "flying",
            lambda: (x := _mission(client, mid))["state"] in ("flying", "failed") and x,
            timeout_s=40,
        )
        assert m["state"] == "flying", m["reason"]
        assert not any(e["kind"] == "upload_failed" for e in m["events"]), m["events"]
        vs = client.get("/vehicles").json()["data"]
        assert all(v["ready"] and v["position_estimated"] and v["lat"] is not None for v in vs), vs
        client.post(f"/missions/{mid}/abort", headers=auth)


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_completed_only_once_every_vehicle_is_on_the_ground(
    settings_factory, auth, wait_for, firmware
):
    settings = settings_factory(
        emulate=3,
        emulator_speedup=10.0,
        firmware=firmware,
        heartbeat_timeout_s=2.0,
        emulator_recharge_s=None,
        mission_timeout_s=120.0,
    )
    with TestClient(create_app(settings), headers=auth) as client:  # reads need the key too
        wait_for("3 vehicles", lambda: client.get("/vehicles").json()["count"] >= 3, timeout_s=10)
        emu = client.app.state.control.emulator
        mid = client.post(
            "/missions", json={"planner": "greedy", "n_vehicles": 3}, headers=auth
        ).json()["id"]
        m = wait_for("the mission to end", lambda: _ended(client, mid), timeout_s=110)
        states = emu.states()
        assert m["state"] == "completed", m["reason"]
        for s in states.values():
            assert not s.armed and s.relative_altitude_m < 0.5, s
        # the state is stored before its event (both in order on the writer thread)
        m = wait_for(
            "the completed event", lambda: _with_event(client, mid, "completed"), timeout_s=10
        )
        kinds = [e["kind"] for e in m["events"]]
        assert "sent_home" in kinds and "landed" in kinds, kinds
        assert kinds.index("completed") > max(k for k, e in enumerate(kinds) if e == "landed")


def _fly_with_a_leave(settings_factory, auth, wait_for, firmware):
    settings = settings_factory(
        emulate=3,
        emulator_speedup=10.0,
        firmware=firmware,
        heartbeat_timeout_s=2.0,
        emulator_recharge_s=None,
        mission_timeout_s=150.0,
    )
    with TestClient(create_app(settings), headers=auth) as client:  # reads need the key too
        wait_for("3 vehicles", lambda: client.get("/vehicles").json()["count"] >= 3, timeout_s=10)
        emu = client.app.state.control.emulator
        mid = client.post(
            "/missions", json={"planner": "greedy", "n_vehicles": 3}, headers=auth
        ).json()["id"]
        wait_for(
            "visits",
            lambda: sum(u["visits"] for u in _mission(client, mid)["uavs"]) >= 4,
            timeout_s=40,
        )
        m = _mission(client, mid)
        busy = sorted(
            (u for u in m["uavs"] if u["state"] == "flying"),
            key=lambda u: u["plan_index"] - u["plan_len"],
        )
        emu.kill(busy[0]["sysid"])
        m = wait_for("the mission to end", lambda: _ended(client, mid), timeout_s=140)
        return m, emu.states()


def test_a_swarm_change_mid_flight_serves_the_same_demand_on_both_firmwares(
    settings_factory, auth, wait_for
):
    results = {fw: _fly_with_a_leave(settings_factory, auth, wait_for, fw) for fw in FIRMWARES}
    for fw, (m, states) in results.items():
        assert m["state"] == "completed", (fw, m["reason"])
        evs = m["events"]
        assert any(e["kind"] == "replanned" and "left" in e["reason"] for e in evs), (
            fw,
            evs,
        )  # the leave
        assert any(e["kind"] == "handed_over" for e in evs), (
            fw,
            evs,
        )  # the killed one: its link is gone
        for s in states.values():
            assert s.phase.value == "killed" or (not s.armed and s.relative_altitude_m < 0.5), (
                fw,
                s,
            )
    (px4, _), (ap, _) = results["px4"], results["ardupilot"]
    assert px4["demand_satisfaction"] > 0.5
    assert ap["demand_satisfaction"] == pytest.approx(px4["demand_satisfaction"], abs=0.1)
    assert ap["coverage"] == pytest.approx(px4["coverage"], abs=0.15)


@pytest.mark.parametrize("firmware", FIRMWARES)
def test_low_battery_commands_rtl_even_when_the_autopilot_would_not(
    settings_factory, auth, wait_for, firmware
):
    """The vehicle's own battery failsafe is set far below the service's 20 % (5 %): the service
    must command RTL itself, follow the vehicle down, and only then complete the mission."""
    from sim.config import Scenario
    from sim.emulator import EmulatorSwarm, Fault

    settings = settings_factory(
        emulate=0, firmware=firmware, heartbeat_timeout_s=2.0, mission_timeout_s=150.0
    )
    with TestClient(create_app(settings), headers=auth) as client:  # reads need the key too
        port = client.app.state.control.fleet.port
        with EmulatorSwarm(
            2,
            base_port=0,
            gcs_port=port,
            home_lat_lon=(settings.home_lat, settings.home_lon),
            speedup=10.0,
            scenario=Scenario(),
            recharge_s=None,
            firmware=firmware,
            estimator_ready_s=3.0,
            vehicle_options={"low_battery_fraction": 0.05},
        ) as emu:
            wait_for(
                "2 vehicles", lambda: client.get("/vehicles").json()["count"] >= 2, timeout_s=10
            )
            mid = client.post(
                "/missions", json={"planner": "greedy", "n_vehicles": 2}, headers=auth
            ).json()["id"]
            wait_for(
                "visits",
                lambda: sum(u["visits"] for u in _mission(client, mid)["uavs"]) >= 2,
                timeout_s=40,
            )
            m = _mission(client, mid)
            sysid = next(u["sysid"] for u in m["uavs"] if u["state"] == "flying")
            # below the service's 20 %, above the vehicle's own 5 %: at 300 W of 360 kJ and
            # speedup 10 its own failsafe would act only ~16 s (wall) later
            emu.inject(sysid, Fault(battery_fraction=0.18))
            rtl = wait_for(
                "RTL", lambda: (x := emu.vehicle_state(sysid)).mode.name == "RTL" and x, timeout_s=8
            )
            # the service's RTL: the vehicle's own failsafe (5 %) has not acted, and it was still
            # short of its mission's own RTL (the last item)
            assert rtl.battery_fraction > 0.06, rtl.battery_fraction
            assert rtl.current_seq < len(rtl.mission_items) - 1, rtl.current_seq
            m = wait_for("the mission to end", lambda: _ended(client, mid), timeout_s=140)
            assert m["state"] == "completed", m["reason"]
            s = emu.vehicle_state(sysid)
            assert not s.armed and s.relative_altitude_m < 0.5, s
            m = wait_for(
                "the completed event", lambda: _with_event(client, mid, "completed"), timeout_s=10
            )
            evs = [e for e in m["events"] if e["sysid"] == sysid]
            assert any(e["kind"] == "sent_home" and "low battery" in e["reason"] for e in evs), evs
            assert any(e["kind"] == "landed" for e in evs), evs
