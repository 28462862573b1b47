"""The live state of one mission: telemetry turned into the model's state.

A :class:`MissionRun` does for the flown mission what :class:`sim.core.SwarmBatch` does for a
simulated one:

* a **visit** is counted when a UAV's track passes within ``VISIT_RADIUS_SHARE`` of a cell's
  smaller side of the cell's centre (the segment between two telemetry samples is checked, so
  fast simulated flights do not skip cells) and that cell differs from the UAV's last one;
* a visit to a strategic cell with unmet demand serves one unit;
* the energy of a visit is eq. (12) for the move (:meth:`SystemModel.move_energy_j`), booked to
  the strategic or non-strategic account of the entered cell (eq. 13);
* the frame's slot is the base slot of the current plan plus the furthest plan index reached;
* coverage is the share of the cells inside the area polygon (``sim.geo.cells_in_area``) that
  were visited: the no-fly cells outside it cannot be.

Where this departs from the model: a UAV that skips a cell between two samples (or flies a
diagonal) is booked the energy of the Manhattan moves it stands for.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import numpy as np

from api.config import Settings
from api.errors import RequestFieldError, SwarmFullError
from api.fleet.interface import VehicleView
from api.mission.tracks import UavState, UavTrack
from api.schemas import MissionCreate
from sim.config import Scenario, parse_scenario
from sim.errors import ScenarioError
from sim.geo import (
    GeoError,
    GeoOrigin,
    cell_centers_local_m,
    cells_in_area,
    local_to_cell,
    oriented_origin,
    wgs84_to_local,
)
from sim.model import SystemModel

__all__ = ["MissionRun", "UavState", "UavTrack", "scenario_from_request", "VISIT_RADIUS_SHARE"]

#: a cell counts as visited when the track passes this share of its smaller side from its centre
VISIT_RADIUS_SHARE = 0.3


def scenario_from_request(
    body: MissionCreate, *, n_uav: int, settings: Settings
) -> tuple[Scenario, float, float]:
    """The sim scenario of a request, with its origin (lat, lon) of the south-west corner.

    The scenario carries the origin (``area.origin``) and a request's polygon
    (``area.polygon``), so that the planner flies only the cells inside it. A scenario the
    model refuses (a strategic cell outside the polygon ...) raises
    :class:`~api.errors.RequestFieldError` naming the field."""
    ring = None
    if body.area is None:
        lat, lon, w, h = settings.home_lat, settings.home_lon, 440.0, 440.0
    else:
        try:
            lat, lon, w, h = body.area.resolved((settings.home_lat, settings.home_lon))
        except GeoError as err:
            raise _invalid([str(err)]) from None
        ring = body.area.ring()
    rows, cols = body.grid.rows, body.grid.cols
    area: dict[str, Any] = {
        "width_m": w,
        "height_m": h,
        "origin": {"lat": lat, "lon": lon},
        "heading_deg": float(getattr(body.area, "heading_deg", 0.0) or 0.0),
    }
    n_cells = rows * cols
    if ring is not None:
        area["polygon"] = ring
        try:
            n_cells = int(
                cells_in_area(
                    parse_scenario(
                        {
                            "area": area,
                            "grid": {"rows": rows, "cols": cols},
                            "strategic": [],
                            "uav": {"count": 1, "max_count": 1},
                        }
                    )
                ).sum()
            )
        except ScenarioError as err:
            raise _invalid(err.problems) from None
    max_count = max(1, min(n_cells, max(8, n_uav + 4)))
    try:
        sc = parse_scenario(
            {
                "area": area,
                "grid": {"rows": rows, "cols": cols},
                "strategic": [{"cell": list(s.cell), "demand": s.demand} for s in body.strategic],
                "uav": {"count": min(n_uav, max_count), "max_count": max_count},
                "mission": {"t_max_s": body.t_max_s, "slots": body.slots},
            }
        )
    except ScenarioError as err:
        raise _invalid(err.problems) from None
    if settings.kinematics == "firmware":
        # the planners time a move as the vehicles fly it (docs/model.md, item 20)
        from sim.emulator.firmware import calibrated_scenario

        try:
            sc = calibrated_scenario(sc, settings.firmware.value)
        except ScenarioError as err:
            raise _invalid(err.problems) from None
    return sc, lat, lon


def _invalid(problems: list[str]) -> RequestFieldError:
    """A request the model refuses, its fields under the request's ``area``/``strategic``."""
    return RequestFieldError(problems)


class MissionRun:
    """The live state of one mission (see the module docstring)."""

    def __init__(
        self,
        *,
        mission_id: str,
        scenario: Scenario,
        origin: GeoOrigin,
        planner_name: str,
        adopt_joiners: bool = True,
    ) -> None:
        self.mission_id = mission_id
        self.scenario = scenario
        self.model = SystemModel.cached(scenario)
        self.origin = oriented_origin(origin, scenario)  # the grid's heading turns its frame
        self.planner_name = planner_name
        self.adopt_joiners = adopt_joiners
        n = self.model.n_cells
        self.visits = np.zeros(n, dtype=np.int64)
        self.covered = np.zeros(n, dtype=bool)
        self.remaining = self.model.demand.copy()
        self.in_area = cells_in_area(scenario)  # (n_cells,) coverage counts the flyable cells
        self.uavs: dict[int, UavTrack] = {}
        self.plan_version = 0
        self.base_slot = 0
        self.finish_replans = 0
        #: demand units the plan being flown leaves unmet, as the model predicts from the state
        #: it was taken in (None: not known, e.g. a mission stored before it was recorded)
        self.predicted_unmet_units: int | None = None
        #: what cost the mission demand on the way, in order (a vehicle lost, a battery, a
        #: declined or failed replan, the time bound): the reason of an ``incomplete`` end
        self.setbacks: list[str] = []
        #: how many restarts of the service this mission went through (issue 12 §5: a mission
        #: a restart cut into never ends 'completed' with demand unmet)
        self.restarts = 0
        self.lock = asyncio.Lock()
        self.started_wall = time.monotonic()
        ch, cw = scenario.cell_size_m
        self.centres = cell_centers_local_m(scenario)
        self.radius_m = VISIT_RADIUS_SHARE * min(ch, cw)
        self.cell_size = (ch, cw)

    # -- geometry
    def rc(self, flat: int) -> tuple[int, int]:
        return int(flat // self.model.cols), int(flat % self.model.cols)

    def flat(self, r: int, c: int) -> int:
        return r * self.model.cols + c

    def local(self, lat: float, lon: float) -> tuple[float, float]:
        x, y = wgs84_to_local(lat, lon, origin=self.origin)
        return float(x), float(y)

    def cell_at(self, x: float, y: float) -> int:
        """Flat index of the cell at local ``(x, y)``, clipped to the nearest edge cell."""
        row, col = local_to_cell(x, y, scenario=self.scenario, clip=True)
        return self.flat(int(row), int(col))

    # -- roster
    def free_slot(self) -> int:
        used = {
            t.slot for t in self.uavs.values() if t.state in (UavState.WAITING, UavState.FLYING)
        }
        for s in range(self.scenario.uav.max_count):
            if s not in used:
                return s
        raise SwarmFullError(
            f"the swarm is full: the scenario allows {self.scenario.uav.max_count} UAVs"
        )

    def active(self) -> list[UavTrack]:
        return [t for t in self.uavs.values() if t.state in (UavState.WAITING, UavState.FLYING)]

    def unmet_demand(self) -> int:
        """Demand units of the strategic cells not served yet."""
        return int(self.remaining.sum())

    def work_left(self) -> bool:
        """Whether demand is unmet or a cell of the area is unvisited."""
        return self.unmet_demand() > 0 or bool((self.in_area & ~self.covered).any())

    @property
    def slot(self) -> int:
        """The swarm's plan time: the base slot of the current plan plus the least progress
        (index reached in its route) of the vehicles still flying a route of the current plan.

        Each vehicle keeps its own plan clock (its index, from the cells it visited); vehicles
        fly their routes at their own pace (a hover takes the model's ``uav.hover_s``), so one
        that finished its route early is not where the others are. The least progress is the
        time every vehicle still has in the frame: a replan from the furthest index (as before)
        took the slots of the later visits away from the vehicles that had them to fly. With no
        route left to fly, the furthest index of the current plan counts."""
        cur = [
            t for t in self.uavs.values() if t.plan_cells and t.plan_version == self.plan_version
        ]
        left = [t.plan_index for t in cur if t.state == UavState.FLYING and not t.plan_done()]
        idx = left or [t.plan_index for t in cur]
        step = min(idx) if left else (max(idx) if idx else 0)
        return int(min(self.scenario.mission.slots - 1, self.base_slot + step))

    # -- telemetry -> state
    def observe(self, t: UavTrack, v: VehicleView) -> list[int]:
        """Feed one telemetry sample; returns the flat cells visited since the last one (from
        the sampled path and the autopilot's reached items: :func:`api.mission.visits.observe`)."""
        from api.mission.visits import observe

        return observe(self, t, v)

    def visit(self, t: UavTrack, c: int) -> None:
        m = self.model
        if t.cell >= 0:
            (r0, c0), (r1, c1) = self.rc(t.cell), self.rc(c)
            dr, dc = r1 - r0, c1 - c0
            steps = max(1, abs(dr) + abs(dc))
            if abs(dr) >= abs(dc):
                a = 2 if dr > 0 else 1
            else:
                a = 3 if dc > 0 else 4
        else:
            steps, a = 1, 1
        e = float(m.move_energy_j(np.array(a), np.array(c))) + (
            steps - 1
        ) * self.scenario.uav.p_oper_w * float(m.action_travel_s[a])
        t.energy_j += e
        if m.strategic[c]:
            t.energy_strategic_j += e
        else:
            t.energy_non_strategic_j += e
        t.time_used_s += steps * float(m.action_travel_s[a]) + float(m.cell_data_s[c])
        self.visits[c] += 1
        self.covered[c] = True
        if self.remaining[c] > 0:
            self.remaining[c] -= 1
        t.track.append(c)
        t.cell = c
        for j in range(t.plan_index + 1, len(t.plan_cells)):
            if t.plan_cells[j] == c:
                t.plan_index = j
                break

    # -- metrics
    def metrics(self) -> dict[str, float]:
        m = self.model
        strat = m.strategic
        if strat.any():
            sat = float(np.mean(np.minimum(1.0, self.visits[strat] / m.demand[strat])))
        else:
            sat = 1.0
        ts = list(self.uavs.values())
        return {
            "demand_satisfaction": sat,
            "coverage": float(self.covered[self.in_area].mean()) if self.in_area.any() else 0.0,
            "energy_j": float(sum(t.energy_j for t in ts)),
            "energy_strategic_j": float(sum(t.energy_strategic_j for t in ts)),
            "energy_non_strategic_j": float(sum(t.energy_non_strategic_j for t in ts)),
            "unmet_demand": float(self.remaining.sum()),
        }

    # -- planning
    def swarm_state(self, views: dict[int, VehicleView]) -> tuple[Any, dict[int, int]]:
        """The planner's :class:`~planner.base.SwarmState` for the active UAVs, and the
        sysid -> slot roster it is keyed by."""
        from planner.base import SwarmState

        taken: set[int] = set()
        cells: dict[int, tuple[int, int]] = {}
        roster: dict[int, int] = {}
        for t in sorted(self.active(), key=lambda t: t.slot):
            v = views.get(t.sysid)
            c = t.cell
            if (
                v is not None
                and v.lat_deg is not None
                and v.lon_deg is not None
                and (t.cell < 0 or t.state == UavState.FLYING)
            ):
                x, y = self.local(v.lat_deg, v.lon_deg)
                c = self.cell_at(x, y)
            if c < 0:
                c = int(self.model.start_cells[t.slot % len(self.model.start_cells)])
            c = self._free_near(c, taken)
            taken.add(c)
            # not written to the track: a replan that is declined leaves the vehicle's last
            # visited cell as it was (else the visit into the cell it is entering would be
            # taken for the cell it is in, and never counted); apply_plan moves it there
            cells[t.slot] = self.rc(c)
            roster[t.sysid] = t.slot
        remaining = {
            self.rc(int(k)): int(self.remaining[k]) for k in np.flatnonzero(self.model.strategic)
        }
        visited = frozenset(self.rc(int(k)) for k in np.flatnonzero(self.covered))
        time_used = {t.slot: t.time_used_s for t in self.active()}
        battery = {}
        for t in self.active():
            v = views.get(t.sysid)
            if v is not None and v.battery_fraction is not None:
                battery[t.slot] = float(max(0.0, min(1.0, v.battery_fraction)))
        state = SwarmState(
            cells=cells,
            slot=self.slot if self.plan_version else 0,
            remaining_demand=remaining,
            visited=visited,
            time_used_s=time_used,
            battery_fraction=battery,
        )
        return state, roster

    def _free_near(self, c: int, taken: set[int]) -> int:
        if c not in taken:
            return c
        seen, frontier = {c}, [c]
        while frontier:
            nxt = []
            for f in frontier:
                for t in self.model.move_target[f, 1:]:
                    t = int(t)
                    if t >= 0 and t not in seen:
                        if t not in taken:
                            return t
                        seen.add(t)
                        nxt.append(t)
            frontier = nxt
        raise SwarmFullError("no free cell for every UAV")

    def apply_plan(self, plan_json: dict[str, Any], roster: dict[int, int], base_slot: int) -> None:
        by_slot = {u["id"]: u["cells"] for u in plan_json["uavs"]}
        for sysid, slot in roster.items():
            t = self.uavs[sysid]
            t.plan_cells = [self.flat(r, c) for r, c in by_slot.get(slot, [])]
            if t.plan_cells:
                t.cell = t.plan_cells[0]  # the cell the plan starts it from
            t.plan_index = 0
            t.plan_version = self.plan_version + 1
        self.base_slot = base_slot
        self.plan_version += 1

    # -- persistence
    def to_progress(self) -> dict[str, Any]:
        out = {
            "plan_version": self.plan_version,
            "base_slot": self.base_slot,
            "slot": self.slot,
            "adopt_joiners": self.adopt_joiners,
            "restarts": self.restarts,
            "predicted_unmet_units": self.predicted_unmet_units,
            "setbacks": self.setbacks[-20:],
            "visits": self.visits.tolist(),
            "covered": self.covered.astype(int).tolist(),
            "remaining": self.remaining.tolist(),
            "uavs": {
                str(t.sysid): {
                    "slot": t.slot,
                    "state": t.state.value,
                    "cell": list(self.rc(t.cell)) if t.cell >= 0 else None,
                    "track": [list(self.rc(c)) for c in t.track],
                    "plan_cells": [list(self.rc(c)) for c in t.plan_cells],
                    "plan_index": t.plan_index,
                    "plan_version": t.plan_version,
                    "time_used_s": t.time_used_s,
                    "energy_j": t.energy_j,
                    "energy_strategic_j": t.energy_strategic_j,
                    "energy_non_strategic_j": t.energy_non_strategic_j,
                    "airborne_seen": t.airborne_seen,
                    "reflown": t.reflown,
                }
                for t in self.uavs.values()
            },
        }
        out.update(self.metrics())
        return out

    def load_progress(self, p: dict[str, Any]) -> None:
        self.plan_version = int(p.get("plan_version", 0))
        self.base_slot = int(p.get("base_slot", 0))
        self.adopt_joiners = bool(p.get("adopt_joiners", True))
        self.restarts = int(p.get("restarts", 0))
        pu = p.get("predicted_unmet_units")
        self.predicted_unmet_units = None if pu is None else int(pu)
        self.setbacks = [str(s) for s in p.get("setbacks", [])]
        if p.get("visits"):
            self.visits = np.asarray(p["visits"], dtype=np.int64)
            self.covered = np.asarray(p["covered"], dtype=bool)
            self.remaining = np.asarray(p["remaining"], dtype=np.int64)
        for s, u in (p.get("uavs") or {}).items():
            t = UavTrack(sysid=int(s), slot=int(u["slot"]), state=UavState(u["state"]))
            t.cell = self.flat(*u["cell"]) if u.get("cell") else -1
            t.track = [self.flat(r, c) for r, c in u.get("track", [])]
            t.plan_cells = [self.flat(r, c) for r, c in u.get("plan_cells", [])]
            t.plan_index = int(u.get("plan_index", 0))
            # rows stored before plan versions per vehicle: each counted as current
            t.plan_version = int(u.get("plan_version", self.plan_version))
            t.time_used_s = float(u.get("time_used_s", 0.0))
            t.energy_j = float(u.get("energy_j", 0.0))
            t.energy_strategic_j = float(u.get("energy_strategic_j", 0.0))
            t.energy_non_strategic_j = float(u.get("energy_non_strategic_j", 0.0))
            t.airborne_seen = bool(u.get("airborne_seen", False))
            t.reflown = int(u.get("reflown", 0))
            self.uavs[t.sysid] = t
