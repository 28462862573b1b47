"""MissionRun: telemetry -> visits, served demand, energy and the planner's state, against
hand-computed values (no sockets)."""

from __future__ import annotations

import numpy as np
import pytest

from api.fleet import VehicleView
from api.run import MissionRun, UavTrack
from mavlink_bridge.geodesy import GeoOrigin, cell_center_wgs84
from sim.config import Scenario

ORIGIN = GeoOrigin(25.3, 51.5)


def _run() -> MissionRun:
    run = MissionRun(mission_id="m", scenario=Scenario(), origin=ORIGIN, planner_name="greedy")
    run.uavs[1] = UavTrack(sysid=1, slot=0, state="flying", cell=run.flat(4, 0))
    return run


def _at(run: MissionRun, r: float, c: float, alt: float = 100.0) -> VehicleView:
    lat, lon = cell_center_wgs84(r, c, origin=ORIGIN, scenario=run.scenario)
    return VehicleView(
        sysid=1,
        lat_deg=float(lat),
        lon_deg=float(lon),
        relative_alt_m=alt,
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
    run.uavs[2] = UavTrack(sysid=2, slot=1, state="waiting")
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
