"""The value of flying routes from the swarm's true state: the J a replan is judged by.

A replan is taken only when the new plan's J from the state the swarm is in is at least the J of
the plan being flown, continued from that same state (issue 22 §2). Both are the frame's return
of :class:`sim.core.SwarmBatch` (docs/objective.md) from the state, with each UAV flying its
route's cells in order and hovering once the route is done; a UAV with no route hovers (a joiner
the plan being flown knows nothing of). No I/O: the run hands in the state and the routes.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from api.mission.tracks import UavState
from planner.base import SwarmState, state_to_core
from sim.model import SystemModel

if TYPE_CHECKING:
    from api.fleet.interface import VehicleView
    from api.mission.run import MissionRun

#: ``event(kind, reason, mission_id=..., **data)``: the mission's event log
Event = Callable[..., Any]

__all__ = [
    "RoutesOutcome",
    "routes_outcome",
    "routes_of_plan",
    "routes_left",
    "judge_replan",
    "idle_waiting",
    "battery_short",
]


@dataclass(frozen=True)
class RoutesOutcome:
    """What the model predicts for routes flown from a state to the end of the frame."""

    j: float  #: the frame's return from the state (docs/objective.md)
    unmet_units: int  #: strategic demand units still unmet at the end
    energy_j: dict[int, float]  #: UAV slot -> eq. (12) energy of its route from the state


def routes_outcome(
    model: SystemModel, state: SwarmState, routes: Mapping[int, Sequence[int]]
) -> RoutesOutcome:
    """J of flying ``routes`` (UAV slot -> flat cells still to fly, the current cell excluded)
    from ``state`` to the end of the frame, and the demand left; UAVs of the state without a
    route hover."""
    core = state_to_core(model, state)
    todo = {u: list(routes.get(u, ())) for u in state.cells if u < core.U}
    ptr = dict.fromkeys(todo, 0)
    targets = model.move_target
    start_energy = {u: float(core.energy_j[0, u]) for u in todo}
    total = 0.0
    while not core.done[0]:
        # each UAV heads for the next cell of its route from where it is: a move the model
        # blocks (another UAV's cell, as vehicles flying at their own pace meet) is tried again
        # the next slot instead of shifting the rest of the route by one cell
        a = np.zeros((1, core.U), dtype=np.int64)
        aim: dict[int, int] = {}
        for u, route in todo.items():
            cur = int(core.pos[0, u])
            while ptr[u] < len(route):
                tgt = int(route[ptr[u]])
                if tgt == cur:  # a hover of the route
                    aim[u] = tgt
                    break
                hit = np.flatnonzero(targets[cur, 1:] == tgt)
                if len(hit):
                    a[0, u] = int(hit[0]) + 1
                    aim[u] = tgt
                    break
                ptr[u] += 1  # not one move away: the route cannot be flown from here
        r, _ = core.step(a)
        total += float(r.sum())
        for u, tgt in aim.items():
            if int(core.pos[0, u]) == tgt:
                ptr[u] += 1
    return RoutesOutcome(
        j=total,
        unmet_units=int(core.remaining_total[0]),
        energy_j={u: float(core.energy_j[0, u]) - e for u, e in start_energy.items()},
    )


def routes_of_plan(run: MissionRun, plan_json: Mapping[str, Any]) -> dict[int, list[int]]:
    """UAV slot -> the flat cells of its route in a plan's JSON, its start cell excluded."""
    cols = run.model.cols
    return {int(u["id"]): [r * cols + c for r, c in u["cells"][1:]] for u in plan_json["uavs"]}


def battery_short(
    run: MissionRun,
    state: SwarmState,
    roster: Mapping[int, int],
    plan_json: Mapping[str, Any],
    views: Mapping[int, VehicleView],
    *,
    need: Mapping[int, float],
) -> dict[int, str]:
    """sysid -> why, for each vehicle whose route needs more energy than its battery holds above
    the reserve (``uav.low_battery_fraction`` of ``uav.battery_j``): such a vehicle would leave
    on a low battery before its route is done (issue 22 §4). The need is the route's eq. (12)
    energy plus ``P_oper`` times what the model does not count: the climb and the descent at
    ``uav.kinematics.climb_m_s`` and the straight way back to its launch cell. A vehicle that
    reports no battery is taken as full. ``need``: UAV slot -> the route's eq. (12) energy
    (:attr:`RoutesOutcome.energy_j` of the plan, computed once by the caller)."""
    uav = run.scenario.uav
    routes = routes_of_plan(run, plan_json)
    centres = run.centres
    out: dict[int, str] = {}
    for sysid, slot in roster.items():
        v = views.get(sysid)
        frac = 1.0 if v is None or v.battery_fraction is None else float(v.battery_fraction)
        have_j = (frac - uav.low_battery_fraction) * uav.battery_j
        r0, c0 = state.cells[slot]
        start = r0 * run.model.cols + c0
        end = (routes.get(slot) or [start])[-1]
        # what eq. (12) leaves out of a route and the vehicle still flies: the climb to the
        # altitude and the descent (at the copter's climb rate), and the way back to launch
        home_s = float(np.linalg.norm(centres[end] - centres[start])) / uav.speed_m_s
        overhead_s = 2.0 * uav.altitude_m / uav.kinematics.climb_m_s + home_s
        need_j = need.get(slot, 0.0) + uav.p_oper_w * overhead_s
        if need_j > have_j:
            out[sysid] = (
                f"vehicle {sysid}: its route needs {need_j / 1000:.1f} kJ, its battery at "
                f"{100 * frac:.0f} % holds {max(have_j, 0.0) / 1000:.1f} kJ above the "
                f"{100 * uav.low_battery_fraction:.0f} % reserve"
            )
    return out


def routes_left(
    run: MissionRun, roster: Mapping[int, int], *, here: Mapping[int, int] | None = None
) -> dict[int, list[int]]:
    """UAV slot -> the cells of the current plan each vehicle of ``roster`` (sysid -> slot)
    still has to fly from the cell it last visited (``t.cell``; or ``here[slot]``, a flat
    cell); a vehicle with no route of the current plan gets none (it hovers)."""
    out: dict[int, list[int]] = {}
    for sysid, slot in roster.items():
        t = run.uavs[sysid]
        if t.plan_version != run.plan_version or not t.plan_cells:
            continue
        cells = t.plan_cells
        at = t.cell if here is None else here.get(slot, t.cell)
        j = t.plan_index
        for k in range(t.plan_index, len(cells)):
            if cells[k] == at:
                j = k
                break
        out[slot] = list(cells[j + 1 :])
    return out


def judge_replan(
    run: MissionRun,
    state: Any,
    roster: dict[int, int],
    plan_json: dict[str, Any],
    *,
    reason: str,
    event: Event,
) -> tuple[float, float | None] | None:
    """The new plan's J and the J of the plan being flown, both from ``state`` (issue 22
    §2); None (and a ``replan_declined`` event) when the new plan's is lower: the current
    plan flies on. Only the vehicles flying the current plan continue it; a joiner, or a
    vehicle on the ground waiting to fly again, hovers in the plan being flown."""
    new = routes_outcome(run.model, state, routes_of_plan(run, plan_json))
    if run.plan_version == 0:
        run.predicted_unmet_units = new.unmet_units
        return new.j, None
    flying = {s: slot for s, slot in roster.items() if run.uavs[s].state == UavState.FLYING}
    cur_state, cur_routes = _flown_on(run, state, flying)
    cur = routes_outcome(run.model, cur_state, cur_routes)
    # the frame's return pays every UAV-slot a legal move (docs/objective.md): a vehicle left
    # on the ground in the plan being flown earns the hovers of the slots left, as in the model
    idle = len(state.cells) - len(cur_state.cells)
    slots_left = max(0, run.scenario.mission.slots - state.slot)
    cur = replace(cur, j=cur.j + idle * slots_left * run.scenario.reward.valid)
    if new.j + 1e-9 < cur.j:
        event(
            "replan_declined",
            f"{reason}: the new plan's J {new.j:.3f} from the swarm's state is below the J of the plan "
            f"being flown ({cur.j:.3f}): it flies on",
            mission_id=run.mission_id,
            predicted_j=round(new.j, 4),
            flown_plan_j=round(cur.j, 4),
            slot=state.slot,
        )
        run.predicted_unmet_units = cur.unmet_units
        return None
    run.predicted_unmet_units = new.unmet_units
    return new.j, cur.j


def idle_waiting(
    run: MissionRun,
    roster: Mapping[int, int],
    *,
    event: Event,
    why: str = "the plan being flown serves as much without it",
) -> None:
    """After a declined or failed replan: a vehicle waiting on the ground with no route of the
    plan being flown has no work (it would hold the mission open)."""
    for sysid in roster:
        t = run.uavs[sysid]
        if t.state == UavState.WAITING:
            t.state = UavState.FINISHED
            event(
                "finished",
                f"vehicle {sysid} has no work: {why}",
                mission_id=run.mission_id,
                sysid=sysid,
            )


def _flown_on(
    run: MissionRun, state: SwarmState, flying: Mapping[int, int]
) -> tuple[SwarmState, dict[int, list[int]]]:
    """The state and routes of the plan being flown, continued: each vehicle flying a route of
    it from the cell it last visited (where its route goes on; the cell it is entering is
    still to be served). The vehicles not flying (a joiner, one waiting on the ground) are
    left out: on the ground they stand in no one's way, which the model, one UAV a cell, would
    not know (:func:`judge_replan` adds the hovers they would be paid). Where two vehicles
    would share a cell, every one starts from ``state``'s cell instead."""
    on = set(flying.values())
    cells = {slot: rc for slot, rc in state.cells.items() if slot in on}
    for sysid, slot in flying.items():
        t = run.uavs[sysid]
        if t.cell >= 0 and t.plan_version == run.plan_version and t.plan_cells:
            cells[slot] = run.rc(t.cell)
    if len(set(cells.values())) == len(cells):
        return replace(state, cells=cells), routes_left(run, flying)
    here = {slot: run.flat(*state.cells[slot]) for slot in flying.values()}
    return replace(state, cells={s: state.cells[s] for s in on}), routes_left(
        run, flying, here=here
    )
