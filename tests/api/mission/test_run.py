"""MissionRun: telemetry -> visits, served demand, energy and the planner's state, against
hand-computed values (no sockets)."""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import pytest

from api.fleet.interface import VehicleView
from api.mission.run import MissionRun, UavState, UavTrack
from mavlink_bridge.geodesy import GeoOrigin, cell_center_wgs84
from sim.config import Scenario

ORIGIN = GeoOrigin(25.3, 51.5)


def _run() -> MissionRun:
    run = MissionRun(mission_id="m", scenario=Scenario(), origin=ORIGIN, planner_name="greedy")
    run.uavs[1] = UavTrack(sysid=1, slot=0, state=UavState.FLYING, cell=run.flat(4, 0))
    return run


def _at(run: MissionRun, r: float, c: float, alt: float = 100.0) -> VehicleView:
    lat, lon = cell_center_wgs84(r, c, origin=ORIGIN, scenario=run.scenario)
    return VehicleView(
        sysid=1,
        lat_deg=float(lat),
        lon_deg=float(lon),
        relative_altitude_m=alt,
        battery_fraction=1.0,
        mode="mission",
        armed=True,
        in_air=True,
        last_heartbeat_s=0.1,
        healthy=True,
    )


def test_a_fast_pass_over_three_cells_counts_each_once():
    run = _run()
    t = run.uavs[1]
    assert run.observe(t, _at(run, 4, 0)) == []  # the start cell is no visit
    # one sample jumps from (4,0) to (1,0): the segment crosses the centres of (3,0), (2,0), (1,0)
    got = run.observe(t, _at(run, 1, 0))
    assert got == [run.flat(3, 0), run.flat(2, 0), run.flat(1, 0)]
    assert run.observe(t, _at(run, 1, 0)) == []  # hovering is no new visit
    assert run.visits.sum() == 3 and run.covered.sum() == 3
    assert t.track == got


def test_demand_and_energy_by_hand():
    run = _run()
    t = run.uavs[1]
    m = run.model
    run.observe(t, _at(run, 4, 0))
    run.observe(t, _at(run, 3, 0))
    run.observe(t, _at(run, 2, 0))  # (2, 0) is strategic with demand 2
    k = run.flat(2, 0)
    assert run.remaining[k] == 1
    e = float(m.move_energy_j(np.array(1), np.array(run.flat(3, 0)))) + float(
        m.move_energy_j(np.array(1), np.array(k))
    )
    assert t.energy_j == pytest.approx(e)
    assert t.energy_strategic_j == pytest.approx(float(m.move_energy_j(np.array(1), np.array(k))))
    met = run.metrics()
    # strategic cells: (1,3) 0/3, (2,0) 1/2, (4,3) 0/2 -> mean(0, 0.5, 0) = 1/6
    assert met["demand_satisfaction"] == pytest.approx(1 / 6)
    assert met["coverage"] == pytest.approx(2 / 25)


def test_low_samples_and_ground_vehicles_are_ignored():
    run = _run()
    t = run.uavs[1]
    run.observe(t, _at(run, 4, 0, alt=10.0))
    assert run.observe(t, _at(run, 2, 0, alt=10.0)) == []  # climbing: below half the altitude
    t.state = "waiting"
    assert run.observe(t, _at(run, 1, 0)) == []


def test_swarm_state_and_progress_round_trip():
    run = _run()
    run.uavs[2] = UavTrack(sysid=2, slot=1, state=UavState.WAITING)
    t = run.uavs[1]
    run.observe(t, _at(run, 4, 0))
    run.observe(t, _at(run, 3, 0))
    views = {1: _at(run, 3, 0), 2: _at(run, 3, 0, alt=0.0)}  # both report the same cell
    state, roster = run.swarm_state(views)
    assert roster == {1: 0, 2: 1}
    assert state.cells[0] == (3, 0) and state.cells[1] != (
        3,
        0,
    )  # the second is moved to a free cell
    assert (3, 0) in state.visited and state.remaining_demand[(2, 0)] == 2
    again = MissionRun(mission_id="m", scenario=Scenario(), origin=ORIGIN, planner_name="greedy")
    again.load_progress(run.to_progress())
    assert again.to_progress() == run.to_progress()


# ------------------------------------------------ a 'flying' UAV on the ground (the restart stall)
def test_a_plan_ending_in_a_hover_is_done_at_its_last_cell():
    run = _run()
    t = run.uavs[1]
    a, b, c = run.flat(4, 0), run.flat(3, 0), run.flat(2, 0)
    t.plan_cells, t.plan_index = [a, b, c, c, c], 0
    run.observe(t, _at(run, 4, 0))
    run.observe(t, _at(run, 3, 0))
    assert not t.plan_done()
    run.observe(t, _at(run, 2, 0))
    # the visit sets the index to the first of the hovers, never to the last item
    assert t.plan_index == 2 and t.plan_index < len(t.plan_cells) - 1
    assert t.plan_done()


class _Fleet:
    def __init__(self, view: VehicleView) -> None:
        self.view = view

    def vehicles(self) -> dict[int, VehicleView]:
        return {self.view.sysid: self.view}


class _Store:
    def __init__(self) -> None:
        self.events: list[tuple[str, str]] = []

    def event(self, kind: str, reason: str = "", **kw) -> None:
        self.events.append((kind, reason))

    def save(self, run, **kw) -> None:
        pass


class _Flights:
    def __init__(self, run: MissionRun) -> None:
        self.runs = {run.mission_id: run}
        self.replans: list[str] = []
        self.done: list[str] = []

    def spawn_replan(self, run, reason: str) -> None:
        self.replans.append(reason)

    def check_done(self, run) -> None:
        self.done.append(run.mission_id)

    def spawn(self, coro, *, name: str) -> None:
        coro.close()

    def homes(self, run):
        class _Homes:
            def step(self, views, spawn) -> bool:
                return False

        return _Homes()


def _grounded(run: MissionRun):
    from dataclasses import replace

    from api.mission.decisions import Decisions

    view = replace(_at(run, 3, 0, alt=0.0), armed=False, in_air=False)
    store, flights = _Store(), _Flights(run)
    fake: Any = type("Settings", (), {"mission_timeout_s": 1e9})()  # all the tick reads
    hub: Any = type("Hub", (), {"publish": lambda self, msg: None})()
    d = Decisions(
        settings=fake,
        fleet=cast(Any, _Fleet(view)),
        store=cast(Any, store),
        flights=cast(Any, flights),
        hub=hub,
    )
    return d, store, flights


def test_a_flying_uav_that_stays_on_the_ground_with_its_plan_unfinished_flies_again(
    monkeypatch,
):
    """The restart stall: a vehicle that was landing when the restarted service sent it a new
    mission accepted it and stayed on the ground, disarmed; it was 'flying' for ever (the only
    rule that ended it wanted the plan's last item). Now it is flown again after the grace,
    at most MAX_REFLIGHTS times, then it leaves the swarm."""
    import api.mission.decisions as decisions

    run = _run()
    t = run.uavs[1]
    t.plan_cells = [run.flat(4, 0), run.flat(3, 0), run.flat(2, 0), run.flat(1, 0)]
    t.airborne_seen = True
    d, store, flights = _grounded(run)
    clock = [1000.0]
    monkeypatch.setattr(decisions.time, "monotonic", lambda: clock[0])
    run.started_wall = clock[0]
    for k in range(decisions.MAX_REFLIGHTS):
        d.tick()  # first seen on the ground
        assert t.state == "flying" and not flights.replans[k:]
        clock[0] += decisions.GROUNDED_GRACE_S + 0.1
        d.tick()
        assert t.state == "waiting" and t.reflown == k + 1 and len(flights.replans) == k + 1
        assert store.events[-1][0] == "stalled"
        t.state, t.airborne_seen = UavState.FLYING, True  # the replan flew it; it stays down again
    d.tick()
    clock[0] += decisions.GROUNDED_GRACE_S + 0.1
    d.tick()
    assert t.state == "left" and store.events[-1][0] == "left"
    assert len(flights.replans) == decisions.MAX_REFLIGHTS


def test_a_flying_uav_on_the_ground_at_its_plan_end_is_finished_at_once(monkeypatch):
    run = _run()
    t = run.uavs[1]
    t.plan_cells = [run.flat(4, 0), run.flat(3, 0), run.flat(3, 0)]
    t.plan_index, t.cell, t.airborne_seen = 1, run.flat(3, 0), True
    d, store, flights = _grounded(run)
    run.started_wall = __import__("time").monotonic()
    d.tick()
    assert t.state == "finished" and store.events[-1][0] == "finished"
    assert not flights.replans and flights.done == [run.mission_id]


def test_reconcile_state_round_trips():
    run = _run()
    run.restarts = 2
    run.uavs[1].reflown = 1
    again = MissionRun(mission_id="m", scenario=Scenario(), origin=ORIGIN, planner_name="greedy")
    again.load_progress(run.to_progress())
    assert again.restarts == 2 and again.uavs[1].reflown == 1


def test_the_slot_counts_only_the_vehicles_flying_the_current_plan():
    """A vehicle left out of a replan (gone, or done) keeps its last plan; its index in that
    plan must not push the frame's slot on (before: the slot jumped by it, so the next plan
    thought the frame nearly over and left demand unserved)."""
    run = _run()
    run.uavs[2] = UavTrack(sysid=2, slot=1, state=UavState.FLYING, cell=run.flat(4, 1))
    plan = {
        "uavs": [
            {"id": 0, "cells": [[4, 0]] + [[3, 0], [2, 0]] * 6},
            {"id": 1, "cells": [[4, 1]] + [[3, 1], [2, 1]] * 6},
        ]
    }
    run.apply_plan(plan, {1: 0, 2: 1}, base_slot=0)
    run.uavs[1].plan_index, run.uavs[2].plan_index = 10, 3
    assert run.slot == 3  # the least progress of the routes still flown (issue 22: one clock)
    run.uavs[1].state = UavState.LEFT  # vehicle 1 leaves at slot 10: replan vehicle 2 alone
    run.apply_plan({"uavs": [{"id": 1, "cells": [[2, 1], [1, 1], [0, 1]]}]}, {2: 1}, base_slot=10)
    assert run.slot == 10  # not 10 + vehicle 1's stale index 10
    run.uavs[2].plan_index = 2
    assert run.slot == 12
    # the per-vehicle plan version survives a restart of the service
    again = MissionRun(mission_id="m", scenario=Scenario(), origin=ORIGIN, planner_name="greedy")
    again.load_progress(run.to_progress())
    assert again.slot == 12


def _seen(view: VehicleView, *cells: tuple[int, int]) -> VehicleView:
    """``view`` with the autopilot's reached waypoints ``cells`` (MISSION_ITEM_REACHED)."""
    from dataclasses import replace

    return replace(view, reached_cells=tuple(cells))


def test_a_round_trip_between_two_samples_counts_from_the_reached_items():
    run = _run()
    t = run.uavs[1]
    run.observe(t, _at(run, 4, 0))
    assert run.observe(t, _at(run, 3, 0)) == [run.flat(3, 0)]  # seen by the positions
    assert run.observe(t, _seen(_at(run, 3, 0), (3, 0))) == []  # ... then confirmed
    # out to (2, 0) and back to (3, 0) between two samples: the positions see nothing
    back = _seen(_at(run, 3, 0), (3, 0), (2, 0), (3, 0))
    assert run.observe(t, back) == [run.flat(2, 0), run.flat(3, 0)]
    assert run.observe(t, back) == []  # the same reports again are no new visits
    assert run.observe(t, _at(run, 3, 0)) == []  # nor the position they were counted at
    assert run.visits[run.flat(3, 0)] == 2 and run.visits[run.flat(2, 0)] == 1
    assert run.remaining[run.flat(2, 0)] == 1  # demand 2, one unit served
    assert t.track == [run.flat(3, 0), run.flat(2, 0), run.flat(3, 0)]


def test_a_reached_item_first_then_the_positions_count_once():
    run = _run()
    t = run.uavs[1]
    run.observe(t, _at(run, 4, 0))
    assert run.observe(t, _seen(_at(run, 4, 0), (3, 0))) == [run.flat(3, 0)]
    assert run.observe(t, _seen(_at(run, 3, 0), (3, 0))) == []  # the positions get there later
    assert run.observe(t, _seen(_at(run, 2, 0), (3, 0))) == [run.flat(2, 0)]
    assert run.observe(t, _seen(_at(run, 2, 0), (3, 0), (2, 0))) == []
    assert run.visits.sum() == 2 and t.track == [run.flat(3, 0), run.flat(2, 0)]


def test_items_reached_before_the_track_began_are_no_visits():
    run = _run()
    t = run.uavs[1]
    earlier = ((0, 0), (0, 1), (2, 0))  # an earlier mission of this vehicle on the link
    assert run.observe(t, _seen(_at(run, 4, 0), *earlier)) == []
    assert run.observe(t, _seen(_at(run, 4, 0), *earlier, (3, 0))) == [run.flat(3, 0)]
    assert run.visits.sum() == 1
    assert run.observe(t, _seen(_at(run, 3, 0), *earlier, (3, 0))) == []
    t.state = UavState.WAITING  # not flying: reports are taken in, never counted
    assert run.observe(t, _seen(_at(run, 3, 0), *earlier, (3, 0), (2, 0))) == []
    t.state = UavState.FLYING
    assert run.observe(t, _seen(_at(run, 3, 0), *earlier, (3, 0), (2, 0))) == []
    assert run.visits.sum() == 1
