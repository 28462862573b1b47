"""Issue 22: the swarm delivers in the air what the plan promised, and a mission that falls
short says so -- through the real app and the built-in emulator over loopback MAVLink."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from api.main import create_app
from api.mission.plan_value import routes_left
from api.mission.run import MissionRun
from api.mission.tracks import UavState, UavTrack
from planner.base import Planner, register_planner
from sim.config import Scenario
from sim.geo import GeoOrigin
from tests.api.conftest import AUTH

ENDED = ("completed", "incomplete", "failed", "aborted", "interrupted")


@register_planner("test-crash")
class CrashingPlanner(Planner):
    """A planner whose every plan raises (an injected fault; tests only)."""

    def actions(self, core):  # noqa: D102
        raise RuntimeError("injected planner fault")


def _mission(client, mid):
    return client.get(f"/missions/{mid}").json()


def _ended(client, mid):
    m = _mission(client, mid)
    return m if m["state"] in ENDED else None


@pytest.fixture
def emulated(settings_factory, wait_for):
    """A service with 4 emulated vehicles at speedup 20, pomo by default."""

    def make(**kw):
        settings = settings_factory(
            emulate=kw.pop("emulate", 4),
            emulator_speedup=kw.pop("speedup", 20.0),
            heartbeat_timeout_s=2.0,
            emulator_recharge_s=None,
            mission_timeout_s=kw.pop("mission_timeout_s", 90.0),
            planner=kw.pop("planner", "pomo"),
            **kw,
        )
        app = create_app(settings)
        return app

    return make


def test_swarm_clock_is_the_least_progress_of_the_routes_left():
    """A vehicle that finished its route early (its route ends in hovers) does not move the
    swarm's plan time past the vehicles still flying theirs: the slot a replan starts from is
    the least progress of the routes left, not the furthest index (before: vehicle a's 3 made
    it slot 5 + 3, and the later visits of b lost their slots -- issue 22's 5 x 5, 4-UAV case)."""
    sc = Scenario().with_uavs(2)
    run = MissionRun(
        mission_id="m", scenario=sc, origin=GeoOrigin(30.0, 31.0), planner_name="greedy"
    )
    a, b = UavTrack(sysid=1, slot=0), UavTrack(sysid=2, slot=1)
    run.uavs = {1: a, 2: b}
    route_a = [[0, 0], [0, 1], [0, 2], [0, 3]] + [[0, 3]] * 4  # three moves, then hovers
    route_b = [[4, 4], [4, 3], [4, 2], [4, 1], [4, 0], [3, 0], [2, 0], [1, 0]]
    run.apply_plan(
        {"uavs": [{"id": 0, "cells": route_a}, {"id": 1, "cells": route_b}]}, {1: 0, 2: 1}, 5
    )
    for t in (a, b):
        t.state = UavState.FLYING
    a.cell, b.cell = run.flat(0, 0), run.flat(4, 4)
    for c in ((0, 1), (0, 2), (0, 3)):
        run.visit(a, run.flat(*c))  # a flew its three moves: the rest of its route hovers
    run.visit(b, run.flat(4, 3))  # b is one move in
    assert a.plan_done() and a.plan_index == 3 and b.plan_index == 1
    assert run.slot == 5 + 1
    run.visit(b, run.flat(4, 2))
    assert run.slot == 5 + 2
    # the cells each vehicle still has to fly, from where it is
    assert routes_left(run, {1: 0, 2: 1}) == {
        0: [run.flat(0, 3)] * 4,
        1: [run.flat(*c) for c in route_b[3:]],
    }
    b.state = UavState.FINISHED  # no route left to fly anywhere: the furthest index counts
    a.state = UavState.FINISHED
    assert run.slot == 5 + 3


@pytest.mark.slow
def test_the_papers_mission_flies_what_its_plan_predicts(emulated, wait_for):
    """``POST /missions {}`` on 4 emulated vehicles (the README's demo mission without its
    swarm changes): the flight serves at least the first plan's predicted satisfaction, with no
    replan (every vehicle flies its route as planned), and the energy flown is the plan's
    within 10 %. Today's code flew 56-83 % of a plan of 100 % and said ``completed``."""
    app = emulated()
    with TestClient(app, headers=AUTH) as client:
        wait_for("4 vehicles", lambda: client.get("/vehicles").json()["count"] >= 4, timeout_s=20)
        r = client.post("/missions", json={})
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        plan = client.get(f"/missions/{mid}/plan", params={"version": 1}).json()["plan"]
        m = wait_for("the end", lambda: _ended(client, mid), timeout_s=120)
    pred = plan["predicted"]
    assert m["demand_satisfaction"] >= pred["demand_satisfaction"] - 1e-9, m["reason"]
    assert m["state"] == ("completed" if m["demand_satisfaction"] >= 1.0 else "incomplete")
    assert m["replans"] == 0, [e["reason"] for e in m["events"] if e["kind"] == "replanned"]
    assert m["energy_j"] == pytest.approx(pred["energy_j"], rel=0.10)
    kinds = [e["kind"] for e in m["events"]]
    assert "no_replan" in kinds and "replanned" not in kinds


@pytest.mark.slow
def test_a_replan_that_would_serve_less_is_declined(emulated, wait_for):
    """A join replans; when the new plan's J from the swarm's state is below the J of the plan
    being flown (here the replanner only hovers), the plan being flown flies on, with a
    ``replan_declined`` event, and the joiner is told it has no work."""
    app = emulated()
    with TestClient(app, headers=AUTH) as client:
        wait_for("4 vehicles", lambda: client.get("/vehicles").json()["count"] >= 4, timeout_s=20)
        mid = client.post("/missions", json={"n_vehicles": 4}).json()["id"]
        wait_for(
            "visits",
            lambda: sum(u["visits"] for u in _mission(client, mid)["uavs"]) >= 3,
            timeout_s=30,
        )
        control = app.state.control
        control.flights.runs[mid].planner_name = "test-hover"  # every replan now only hovers
        new = control.emulator.add_vehicle()
        m = wait_for("the end", lambda: _ended(client, mid), timeout_s=120)
    kinds = [e["kind"] for e in m["events"]]
    assert "replan_declined" in kinds, kinds
    assert m["plan_version"] == 1
    joiner = next(u for u in m["uavs"] if u["sysid"] == new)
    assert joiner["state"] == "finished" and joiner["visits"] == 0
    assert m["demand_satisfaction"] == 1.0 and m["state"] == "completed", [
        (e["kind"], e["reason"]) for e in m["events"]
    ]


@pytest.mark.slow
def test_a_mission_that_ends_short_is_incomplete_and_says_why(emulated, wait_for):
    """The time bound ends a mission with demand unmet: ``incomplete`` (never ``completed``)
    whose reason names the unmet cells, the units left and the time bound; the event log says
    the same."""
    app = emulated(speedup=2.0, mission_timeout_s=4.0)
    with TestClient(app, headers=AUTH) as client:
        wait_for("4 vehicles", lambda: client.get("/vehicles").json()["count"] >= 4, timeout_s=20)
        mid = client.post("/missions", json={}).json()["id"]
        m = wait_for("the end", lambda: _ended(client, mid), timeout_s=60)
    assert m["state"] == "incomplete", (m["state"], m["reason"])
    assert m["demand_satisfaction"] < 1.0
    left = sum(s["remaining"] for s in m["remaining_demand"])
    assert f"{left} demand units unmet in" in m["reason"] and "time bound" in m["reason"]
    ev = next(e for e in m["events"] if e["kind"] == "incomplete")
    assert ev["data"]["unmet_units"] == left and ev["data"]["unmet_cells"]


@pytest.mark.slow
def test_battery_truth_and_the_second_mission(emulated, wait_for):
    """A vehicle whose route needs more than its battery above the reserve is not launched and
    the operator is told which and why; a battery swap (``POST /vehicles/{id}/recharge``) puts
    it back; the second mission of the service's life flies as cleanly as the first (no stall
    round, no replan)."""
    from sim.emulator.types import Fault

    app = emulated(emulate=4)
    with TestClient(app, headers=AUTH) as client:
        wait_for("4 vehicles", lambda: client.get("/vehicles").json()["count"] >= 4, timeout_s=20)
        emu = app.state.control.emulator
        emu.inject(2, Fault(battery_fraction=0.22))  # above the 20 % reserve, not enough to fly

        def battery(sysid):
            v = next(v for v in client.get("/vehicles").json()["data"] if v["sysid"] == sysid)
            return v["battery_fraction"]

        wait_for("the low battery on the link", lambda: (battery(2) or 1.0) < 0.3, timeout_s=10)
        r = client.post("/missions", json={})
        assert r.status_code == 201, r.text
        mid = r.json()["id"]
        m = wait_for("the end", lambda: _ended(client, mid), timeout_s=120)
        short = [e for e in m["events"] if e["kind"] == "battery_short"]
        assert len(short) == 1 and "vehicle 2:" in short[0]["reason"], [
            (e["kind"], e["reason"]) for e in m["events"]
        ]
        assert sorted(u["sysid"] for u in m["uavs"]) == [1, 3, 4]
        assert m["state"] in ("completed", "incomplete")
        # the swap: refused while flying is covered by the emulator's tests; on the ground it works
        r = client.post("/vehicles/2/recharge")
        assert r.status_code == 200 and r.json()["battery_before"] < 0.3, r.text
        for sysid in (1, 3, 4):
            assert client.post(f"/vehicles/{sysid}/recharge").status_code == 200
        for sysid in (1, 2, 3, 4):
            wait_for("a full battery", lambda s=sysid: (battery(s) or 0) > 0.99, timeout_s=10)
        r = client.post("/missions", json={})
        assert r.status_code == 201, r.text
        mid2 = r.json()["id"]
        m2 = wait_for("the second end", lambda: _ended(client, mid2), timeout_s=120)
    kinds = [e["kind"] for e in m2["events"]]
    assert "stalled" not in kinds and "battery_short" not in kinds, m2["events"]
    assert m2["replans"] == 0 and len(m2["uavs"]) == 4
    assert m2["state"] == "completed", m2["reason"]


def test_recharge_is_refused_without_the_emulator(client, auth):
    r = client.post("/vehicles/1/recharge", headers=auth)
    assert r.status_code == 409
    assert "by hand" in r.json()["detail"]


@pytest.mark.slow
def test_a_planner_that_crashes_mid_mission_is_contained(emulated, wait_for):
    """Issue 25 §5: a replan whose planner raises is a ``replan_failed`` event; the mission
    flies on its current plan and ends truthfully."""
    app = emulated()
    with TestClient(app, headers=AUTH) as client:
        wait_for("4 vehicles", lambda: client.get("/vehicles").json()["count"] >= 4, timeout_s=20)
        mid = client.post("/missions", json={"n_vehicles": 4}).json()["id"]
        wait_for(
            "visits",
            lambda: sum(u["visits"] for u in _mission(client, mid)["uavs"]) >= 3,
            timeout_s=30,
        )
        app.state.control.flights.runs[mid].planner_name = "test-crash"
        app.state.control.emulator.add_vehicle()  # a join: the replan's planner raises
        m = wait_for("the end", lambda: _ended(client, mid), timeout_s=120)
    failed = [e for e in m["events"] if e["kind"] == "replan_failed"]
    assert failed and "injected planner fault" in failed[0]["reason"], m["events"]
    assert m["plan_version"] == 1 and m["state"] == "completed", m["reason"]
