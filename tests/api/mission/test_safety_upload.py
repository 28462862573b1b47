"""Safety before upload, through the real app and the built-in emulator: a mission built for a
place far from the vehicles is refused before anything is sent (naming the items), the area
goes up as a fence with every mission, and ``kinematics=firmware`` plans with the copter
timing the emulator flies."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from api.main import create_app
from mavlink_bridge.mission import MissionType

AUTH = {"Authorization": "Bearer test-key-0123456789"}  # conftest.API_KEY: reads need it too
#: an area 4,000 km from the emulated vehicles' home (a mission without the right origin)
FAR_AREA = {"origin": {"lat": 47.397742, "lon": 8.545594}, "width_m": 440, "height_m": 440}


def _mission(client, mid):
    return client.get(f"/missions/{mid}").json()


def test_a_mission_far_from_the_vehicles_is_refused_naming_the_items(
    settings_factory, auth, wait_for
):
    settings = settings_factory(
        emulate=2, emulator_speedup=10.0, emulator_recharge_s=None, mission_timeout_s=60.0
    )
    with TestClient(create_app(settings), headers=AUTH) as client:
        wait_for("2 vehicles", lambda: client.get("/vehicles").json()["count"] >= 2, timeout_s=15)
        body = {
            "planner": "greedy",
            "n_vehicles": 2,
            "area": FAR_AREA,
        }
        r = client.post("/missions", json=body, headers=auth)
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        m = wait_for(
            "failed",
            lambda: (x := _mission(client, mid))["state"] in ("failed", "flying") and x,
            timeout_s=30,
        )
        assert m["state"] == "failed", m
        failed = [e for e in m["events"] if e["kind"] == "upload_failed"]
        # one per vehicle; the launch's own summary ("new missions for plan v1") may be
        # written before or just after the mission turns failed
        refused = [e for e in failed if e["reason"].startswith("vehicle ")]
        assert len(refused) == 2, m["events"]
        assert all(
            e["reason"].startswith("new missions for plan") for e in failed if e not in refused
        )
        assert all(
            "unsafe mission: item" in e["reason"] and "km from the vehicle's home" in e["reason"]
            for e in refused
        ), refused
        emu = client.app.state.control.emulator
        # nothing was sent: no mission stored, nobody armed
        states = emu.states()
        assert all(not s.mission_items and not s.armed for s in states.values()), {
            k: (len(s.mission_items), s.armed, getattr(s, "mode", None)) for k, s in states.items()
        }


def test_the_area_is_uploaded_as_a_fence_with_the_mission(settings_factory, auth, wait_for):
    settings = settings_factory(
        emulate=1, emulator_speedup=10.0, emulator_recharge_s=None, mission_timeout_s=60.0
    )
    with TestClient(create_app(settings), headers=AUTH) as client:
        wait_for("1 vehicle", lambda: client.get("/vehicles").json()["count"] >= 1, timeout_s=15)
        r = client.post("/missions", json={"planner": "greedy", "n_vehicles": 1}, headers=auth)
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        wait_for(
            "flying",
            lambda: _mission(client, mid)["state"] in ("flying", "completed"),
            timeout_s=30,
        )
        emu = client.app.state.control.emulator
        fence = emu.stored_plan(1, MissionType.FENCE)
        assert len(fence) == 4 and {it.command for it in fence} == {5001}
        client.post(f"/missions/{mid}/abort", headers=auth)


@pytest.mark.parametrize("firmware", ["px4", "ardupilot"])
def test_firmware_kinematics_plans_with_the_copter_timing(settings_factory, auth, firmware):
    from sim.emulator.firmware import personality

    fw = personality(firmware)
    settings = settings_factory(emulate=0, firmware=firmware, kinematics="firmware")
    with TestClient(create_app(settings), headers=AUTH) as client:
        r = client.post(
            "/missions", json={"planner": "greedy", "n_vehicles": 2, "start": False}, headers=auth
        )
        assert r.status_code == 201, r.text
        plan = client.get(f"/missions/{r.json()['id']}/plan").json()["plan"]
    # the climb (100 m at the firmware's climb rate) counts, and T_max still bounds the whole
    done_s = plan["predicted"]["completion_time_s"]
    assert 100.0 / fw.climb_m_s < done_s <= 200.0 + 1e-6, plan["predicted"]


def test_a_mission_uploaded_before_the_position_fix_is_checked_again_before_arming(
    settings_factory, auth, wait_for
):
    """A vehicle without a position estimate can be checked against the fence only; the same
    far mission must not fly once the fix comes: it is refused before arming and cleared."""
    from sim.config import Scenario
    from sim.emulator import EmulatorSwarm

    settings = settings_factory(emulate=0, mission_timeout_s=60.0)
    with TestClient(create_app(settings), headers=AUTH) as client:
        port = client.app.state.control.fleet.port
        with EmulatorSwarm(
            1,
            base_port=0,
            gcs_port=port,
            home_lat_lon=(settings.home_lat, settings.home_lon),
            speedup=10.0,
            scenario=Scenario(),
            recharge_s=None,
            estimator_ready_s=40.0,  # simulated: about 4 s of wall time without a fix
        ) as emu:
            wait_for(
                "1 vehicle", lambda: client.get("/vehicles").json()["count"] >= 1, timeout_s=15
            )
            assert not emu.vehicle_state(1).armed
            body = {
                "planner": "greedy",
                "n_vehicles": 1,
                "area": FAR_AREA,
            }
            r = client.post("/missions", json=body, headers=auth)
            assert r.status_code == 201, r.text
            mid = r.json()["id"]
            m = wait_for(
                "failed",
                lambda: (x := _mission(client, mid))["state"] in ("failed", "flying") and x,
                timeout_s=45,
            )
            assert m["state"] == "failed", m
            refused = [
                e
                for e in m["events"]
                if e["kind"] == "upload_failed" and e["reason"].startswith("vehicle 1")
            ]
            assert len(refused) == 1, m["events"]
            assert "km from the vehicle's home" in refused[0]["reason"], refused
            s = emu.vehicle_state(1)
            assert not s.armed and not s.mission_items, (s.armed, len(s.mission_items))
