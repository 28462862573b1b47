"""POST /vehicles/{sysid}/command through the real app: the key, the 404 and 422 cases, the
vehicle's COMMAND_ACK answered (a fake link that accepts, refuses and stays silent), and, on the
built-in emulator over loopback MAVLink, an operator's hold and land during a mission: the
vehicle leaves the swarm, the others are replanned, and the service never overrides the
operator's mode (abort still brings a held vehicle home)."""

from __future__ import annotations

import asyncio
import time

import pytest
from fastapi.testclient import TestClient

from api.fleet.interface import NullFleet, VehicleView
from api.main import create_app

AUTH = {"Authorization": "Bearer test-key-0123456789"}  # conftest.API_KEY


class _AckFleet(NullFleet):
    """One vehicle (sysid 7) whose answers are scripted per action."""

    description = "fake://acks"

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[int, str]] = []

    def vehicles(self):
        return {
            7: VehicleView(
                sysid=7,
                lat_deg=25.3,
                lon_deg=51.5,
                relative_altitude_m=30.0,
                battery_fraction=0.8,
                mode="mission",
                armed=True,
                in_air=True,
                last_heartbeat_s=0.1,
                healthy=True,
            )
        }

    async def command(self, sysid: int, action: str) -> None:
        from mavlink_bridge.errors import CommandDeniedError, CommandTimeoutError

        self.calls.append((sysid, action))
        await asyncio.sleep(0)
        if action == "land":
            raise CommandDeniedError(sysid=sysid, command=21, result=4)  # MAV_RESULT_FAILED
        if action == "hold":
            raise CommandTimeoutError(
                f"vehicle {sysid}: no COMMAND_ACK for command 176 after 3 tries in 4.50 s",
                sysid=sysid,
                command=176,
                elapsed_s=4.5,
                retries=2,
            )


def test_needs_the_key_and_a_known_vehicle_and_action(client):
    body = {"action": "rtl"}
    assert client.post("/vehicles/1/command", json=body).status_code == 401
    r = client.post(
        "/vehicles/1/command", json=body, headers={"Authorization": "Bearer wrong-key-123456"}
    )
    assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
    r = client.post("/vehicles/9/command", json=body, headers=AUTH)
    assert r.status_code == 404 and r.headers["content-type"].startswith("application/problem+json")
    assert r.json()["detail"] == "no vehicle 9 on the link (on the link: none)"
    for bad in ({"action": "takeoff"}, {}, {"action": "rtl", "force": True}):
        r = client.post("/vehicles/9/command", json=bad, headers=AUTH)
        assert r.status_code == 422, (bad, r.text)
        assert r.json()["errors"][0]["field"] in ("action", "force")
    r = client.post("/vehicles/9/command", json={"action": "takeoff"}, headers=AUTH)
    assert r.json()["detail"].startswith("action: Input should be 'rtl', 'land' or 'hold'")
    for sysid in (0, 256):
        r = client.post(f"/vehicles/{sysid}/command", json=body, headers=AUTH)
        assert r.status_code == 422 and r.json()["detail"].startswith("sysid")
    assert "/vehicles/{sysid}/command" in client.get("/openapi.json").json()["paths"]


def test_answers_the_command_ack(settings):
    fleet = _AckFleet()
    with TestClient(create_app(settings, fleet_factory=lambda s: fleet), headers=AUTH) as c:
        r = c.post("/vehicles/7/command", json={"action": "rtl"}, headers=AUTH)
        assert r.status_code == 200, r.text
        assert r.json() == {
            "sysid": 7,
            "action": "rtl",
            "accepted": True,
            "result": "ACCEPTED",
            "detail": "vehicle 7: rtl accepted",
            "mission_id": None,
        }
        r = c.post("/vehicles/7/command", json={"action": "land"}, headers=AUTH)
        assert r.status_code == 200
        out = r.json()
        assert (
            out["accepted"] is False
            and out["result"] == "FAILED"
            and "MAV_RESULT_FAILED" in out["detail"]
        )
        r = c.post("/vehicles/7/command", json={"action": "hold"}, headers=AUTH)
        assert r.status_code == 504 and r.headers["content-type"].startswith(
            "application/problem+json"
        )
        assert r.json()["detail"].startswith(
            "vehicle 7 did not acknowledge hold: vehicle 7: no COMMAND_ACK"
        )
    assert fleet.calls == [(7, "rtl"), (7, "land"), (7, "hold")]


def test_a_link_without_commands_says_so(settings):
    class _Mute(NullFleet):
        description = "fake://mute"

        def vehicles(self):
            return _AckFleet().vehicles()

    with TestClient(create_app(settings, fleet_factory=lambda s: _Mute()), headers=AUTH) as c:
        r = c.post("/vehicles/7/command", json={"action": "rtl"}, headers=AUTH)
        assert (
            r.status_code == 501
            and r.json()["detail"] == "the link fake://mute takes no vehicle commands"
        )


@pytest.fixture
def flying(settings_factory, wait_for):
    settings = settings_factory(
        emulate=2,
        emulator_speedup=6.0,
        heartbeat_timeout_s=2.0,
        emulator_recharge_s=None,
        mission_timeout_s=120.0,
    )
    app = create_app(settings)
    with TestClient(app, headers=AUTH) as client:
        wait_for("2 vehicles", lambda: client.get("/vehicles").json()["count"] >= 2, timeout_s=20)
        yield app, client


def _vehicle(client, sysid):
    return next(v for v in client.get("/vehicles").json()["data"] if v["sysid"] == sysid)


def _mission(client, mid):
    return client.get(f"/missions/{mid}").json()


def test_operator_hold_and_land_during_a_mission(flying, wait_for):
    app, client = flying
    body = {"planner": "greedy", "t_max_s": 600, "slots": 60}
    r = client.post("/missions", json=body, headers=AUTH)
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    wait_for(
        "both in the air",
        lambda: all(
            (v["relative_altitude_m"] or 0) > 20 and v["mode"] == "mission"
            for v in client.get("/vehicles").json()["data"]
        ),
        timeout_s=60,
    )
    assert _mission(client, mid)["state"] == "flying"

    # hold vehicle 1: it leaves the swarm, vehicle 2 is replanned, nobody commands 1 again
    r = client.post("/vehicles/1/command", json={"action": "hold"}, headers=AUTH)
    assert r.status_code == 200, r.text
    assert (
        r.json()["accepted"] is True
        and r.json()["result"] == "ACCEPTED"
        and r.json()["mission_id"] == mid
    )
    wait_for("vehicle 1 in hold", lambda: _vehicle(client, 1)["mode"] == "hold", timeout_s=10)
    m = wait_for(
        "the replan",
        lambda: (
            (x := _mission(client, mid))
            and any(
                e["kind"] == "replanned" and "operator hold" in e["reason"] for e in x["events"]
            )
            and x
        ),
        timeout_s=15,
    )
    assert {u["sysid"]: u["state"] for u in m["uavs"]}[1] == "left"
    kinds = [e["kind"] for e in m["events"]]
    assert "handed_over" in kinds and "operator_command" in kinds
    t_end = (
        time.monotonic() + 5.0
    )  # longer than the home keeper's retry (3 s): it must not RTL vehicle 1
    while time.monotonic() < t_end:
        assert _vehicle(client, 1)["mode"] == "hold"
        time.sleep(0.2)

    # land vehicle 2: followed down in LAND, never switched to RTL
    r = client.post("/vehicles/2/command", json={"action": "land"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["accepted"] is True, r.text
    modes = set()

    def landed():
        v = _vehicle(client, 2)
        modes.add(v["mode"])
        return not v["armed"] and (v["relative_altitude_m"] or 0) < 1.0

    wait_for("vehicle 2 on the ground", landed, timeout_s=60)
    assert "rtl" not in modes, modes
    m = wait_for(
        "the mission to end",
        lambda: (x := _mission(client, mid))["state"] not in ("flying", "uploading") and x,
        timeout_s=20,
    )
    kinds = [e["kind"] for e in m["events"]]
    assert "followed" in kinds and "landed" in kinds
    assert _vehicle(client, 1)["mode"] == "hold"  # the operator still has it

    # no mission now: the command is just a command
    r = client.post("/vehicles/1/command", json={"action": "rtl"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["accepted"] is True and r.json()["mission_id"] is None
    wait_for("vehicle 1 in RTL", lambda: _vehicle(client, 1)["mode"] == "rtl", timeout_s=10)


def test_abort_brings_a_held_vehicle_home(flying, wait_for):
    app, client = flying
    mid = client.post(
        "/missions", json={"planner": "greedy", "t_max_s": 600, "slots": 60}, headers=AUTH
    ).json()["id"]
    wait_for(
        "both in the air",
        lambda: all(
            (v["relative_altitude_m"] or 0) > 20 and v["mode"] == "mission"
            for v in client.get("/vehicles").json()["data"]
        ),
        timeout_s=60,
    )
    assert (
        client.post("/vehicles/2/command", json={"action": "hold"}, headers=AUTH).json()["accepted"]
        is True
    )
    wait_for("vehicle 2 in hold", lambda: _vehicle(client, 2)["mode"] == "hold", timeout_s=10)
    r = client.post(f"/missions/{mid}/abort", headers=AUTH)
    assert r.status_code == 200 and r.json()["state"] == "aborted"
    # the answer says what each vehicle acknowledged (issue 12 §2)
    outcomes = {v["sysid"]: v for v in r.json()["vehicles"]}
    assert sorted(outcomes) == [1, 2], r.json()
    assert all(v["confirmed"] and v["outcome"] == "accepted" for v in outcomes.values()), outcomes
    assert r.json()["unconfirmed"] == []
    ev = next(e for e in _mission(client, mid)["events"] if e["kind"] == "aborted")
    assert sorted(ev["data"]["rtl"]) == [1, 2]
    health = client.get("/health").json()  # with the key: the link's counters too
    assert set(health["link_counters"]["vehicles"]) >= {"1", "2"}, health["link_counters"]
    wait_for(
        "both in RTL",
        lambda: all(v["mode"] == "rtl" for v in client.get("/vehicles").json()["data"]),
        timeout_s=10,
    )


def test_get_vehicles_reports_the_heading(settings):
    """The heading the page draws each arrow with is part of GET /vehicles, not only of /ws."""

    class _Heading(_AckFleet):
        def vehicles(self):
            (v,) = super().vehicles().values()
            return {7: VehicleView(**{**v.__dict__, "heading_deg": 135.0})}

    with TestClient(
        create_app(settings, fleet_factory=lambda s: _Heading()), headers=AUTH
    ) as client:
        (v,) = client.get("/vehicles", headers=AUTH).json()["data"]
    assert v["sysid"] == 7 and v["heading_deg"] == 135.0
