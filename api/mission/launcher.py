"""New missions: plan and store a request, start a planned mission, preview a plan.

:class:`Launcher` picks the vehicles a request may fly (those on the link), plans through the
:class:`~api.mission.planner_pool.PlannerPool`, stores the mission with its first plan and, when asked,
starts it: the upload and the take-off run in the background, the mission's state says how it
goes. A preview plans the same way and stores nothing.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Any

from api.config import Settings
from api.errors import (
    BatteryShortError,
    IdempotencyKeyReusedError,
    MissionBusyError,
    MissionNotFoundError,
    MissionStateError,
    PreviewBusyError,
    VehiclesUnavailableError,
)
from api.fleet.interface import Fleet, VehicleView
from api.hub import Hub
from api.mission.flights import Flights, run_from_row
from api.mission.plan_value import battery_short, routes_of_plan, routes_outcome
from api.mission.planner_pool import PlannerPool
from api.mission.run import MissionRun, UavTrack, scenario_from_request
from api.schemas import MissionCreate
from api.store import crud
from api.store.mission_store import MissionStore
from api.store.models import Mission, MissionState, utcnow
from sim.config import Scenario
from sim.geo import GeoOrigin

__all__ = ["Launcher", "Preview"]


@dataclass(frozen=True)
class Preview:
    """A plan made by :meth:`Launcher.preview`: nothing stored, nothing flown."""

    planner: str
    scenario: Scenario
    origin: tuple[float, float]  #: (lat, lon) of the area's south-west corner
    roster: dict[int, int]  #: sysid -> the planner's slot
    on_link: list[int]  #: the roster's vehicles that are on the link now
    plan: dict[str, Any]  #: the planner's plan JSON (cells per slot, ``predicted``)
    plan_s: float  #: wall time of the planning


def _on_link(views: dict[int, VehicleView]) -> list[int]:
    return sorted(s for s, v in views.items() if v.healthy)


def _busy(runs: dict[str, MissionRun], detail: str | None = None) -> MissionBusyError:
    busy = next(iter(runs))
    return MissionBusyError(detail or f"mission {busy} is still flying", busy_mission_id=busy)


class Launcher:
    """Creates, starts and previews missions (see the module docstring)."""

    def __init__(
        self,
        *,
        settings: Settings,
        fleet: Fleet,
        store: MissionStore,
        planners: PlannerPool,
        flights: Flights,
        hub: Hub,
    ) -> None:
        self.settings = settings
        self.fleet = fleet
        self.store = store
        self.planners = planners
        self.flights = flights
        self.hub = hub
        self.preview_lock = asyncio.Lock()

    def _sysids(self, body: MissionCreate, views: dict[int, VehicleView]) -> list[int]:
        """The vehicles the request flies (raises when a start cannot have them)."""
        on_link = _on_link(views)
        if body.vehicles is not None:
            sysids = list(body.vehicles)
            missing = [s for s in sysids if s not in on_link]
            if body.start and missing:
                raise VehiclesUnavailableError(
                    f"vehicles {missing} are not on the link (on the link: {on_link or 'none'})"
                )
            return sysids
        sysids = on_link[: body.n_vehicles] if body.n_vehicles else on_link
        if body.start:
            if not sysids:
                raise VehiclesUnavailableError(
                    "no vehicle is on the link; start the emulator (swarmplan serve --emulate N) "
                    "or connect autopilots"
                )
            if body.n_vehicles and len(sysids) < body.n_vehicles:
                raise VehiclesUnavailableError(
                    f"n_vehicles is {body.n_vehicles} but only {len(sysids)} are on the link"
                )
        elif not sysids:
            sysids = list(range(1, (body.n_vehicles or 4) + 1))
        return sysids

    async def create_mission(
        self, body: MissionCreate, *, idempotency_key: str | None
    ) -> tuple[Mission, bool]:
        """Plan and store a mission (and start it when ``body.start``); returns (mission,
        created). A repeated ``Idempotency-Key`` with the same body returns the stored mission."""
        raw = body.model_dump(mode="json")
        h = crud.request_hash(raw)
        if idempotency_key:
            rec = await self.store.db(crud.find_idempotent, key=idempotency_key)
            if rec is not None:
                if rec.request_hash != h:
                    raise IdempotencyKeyReusedError(
                        "this Idempotency-Key was used with a different body; use a new key"
                    )
                m = await self.store.db(crud.get_mission, mission_id=rec.mission_id)
                if m is not None:
                    return m, False
        views = self.fleet.vehicles()
        sysids = self._sysids(body, views)
        if body.start and self.flights.runs:
            busy = next(iter(self.flights.runs))
            raise _busy(
                self.flights.runs, f"mission {busy} is still flying; abort it or wait for it to end"
            )
        planner_name = body.planner or self.planners.default_planner
        scenario, lat, lon = scenario_from_request(body, n_uav=len(sysids), settings=self.settings)
        mission = Mission(
            name=body.name,
            planner=planner_name,
            request={**raw, "_hash": h},
            scenario=scenario.model_dump(mode="json"),
            origin_lat=lat,
            origin_lon=lon,
        )
        run = MissionRun(
            mission_id=mission.id,
            scenario=scenario,
            origin=GeoOrigin(lat, lon),
            planner_name=planner_name,
            adopt_joiners=body.vehicles is None,
        )
        for k, sysid in enumerate(sysids):
            run.uavs[sysid] = UavTrack(sysid=sysid, slot=k)
        state, roster = run.swarm_state(views)
        plan = await self.planners.plan(planner_name, scenario, state)
        plan_json = plan.to_json()
        outcome = routes_outcome(run.model, state, routes_of_plan(run, plan_json))
        short = battery_short(run, state, roster, plan_json, views, need=outcome.energy_j)
        if short and body.start:
            if len(short) == len(roster):
                raise BatteryShortError(list(short.values()))
            for sysid in short:  # plan again without them: their routes go to the others
                del run.uavs[sysid]
            for k, t in enumerate(sorted(run.uavs.values(), key=lambda t: t.slot)):
                t.slot = k
            state, roster = run.swarm_state(views)
            plan = await self.planners.plan(planner_name, scenario, state)
            plan_json = plan.to_json()
            outcome = routes_outcome(run.model, state, routes_of_plan(run, plan_json))
        run.predicted_unmet_units = outcome.unmet_units
        run.apply_plan(plan_json, roster, 0)
        mission.progress = run.to_progress()
        planned: list[Any] = []
        mission = await self.store.db(
            crud.save_new_mission,
            mission=mission,
            plan=plan_json,
            roster=roster,
            idempotency_key=idempotency_key,
            reason=f"initial plan by {planner_name} for {len(roster)} UAVs",
            events_out=planned,
        )
        self.hub.publish({"type": "mission", "id": mission.id, "state": mission.state})
        for why in short.values() if body.start else ():
            self.store.event("battery_short", why, mission_id=mission.id)
        for ev in planned:
            self.hub.publish(  # the "planned" event
                {"type": "event", "event": crud.event_public(ev).model_dump(mode="json")}
            )
        if body.start:
            await self.start_mission(mission.id, run=run)
            mission = await self.store.db(crud.get_mission, mission_id=mission.id) or mission
        return mission, True

    async def start_mission(self, mission_id: str, *, run: MissionRun | None = None) -> None:
        """Upload and fly a planned mission (in the background; the state says how it goes)."""
        runs = self.flights.runs
        if runs and mission_id not in runs:
            raise _busy(runs)
        m = await self.store.db(crud.get_mission, mission_id=mission_id)
        if m is None:
            raise MissionNotFoundError(mission_id)
        if m.state != MissionState.PLANNED:
            raise MissionStateError(
                f"mission {mission_id} is {m.state}; only a planned mission can start",
                mission_id=mission_id,
                state=m.state,
            )
        if runs and mission_id not in runs:
            raise _busy(runs)
        if run is None:
            run = run_from_row(m)
        runs[mission_id] = run
        await self.store.db(
            crud.update_mission,
            mission_id=mission_id,
            state=MissionState.UPLOADING.value,
            reason="uploading the missions",
            started_at=utcnow(),
        )
        run.started_wall = time.monotonic()
        self.store.event(
            "uploading", f"uploading {len(run.active())} missions", mission_id=mission_id
        )
        self.flights.spawn(self._launch(run), name=f"launch-{mission_id}")

    async def _launch(self, run: MissionRun) -> None:
        t0 = time.monotonic()
        async with run.lock:
            rec = await self.store.db(crud.latest_plan, mission_id=run.mission_id)
            assert rec is not None
            ok = await self.flights.upload_and_fly(
                run, rec.plan, [t.sysid for t in run.active()], reason="initial plan"
            )
        if not ok:
            self.flights.finish(run, MissionState.FAILED, "no vehicle accepted its mission")
            return
        self.store.save(run, state=MissionState.FLYING.value, reason="flying")
        self.store.event(
            "flying",
            f"{len(run.active())} vehicles flying",
            mission_id=run.mission_id,
            latency_s=round(time.monotonic() - t0, 3),
        )

    async def preview(self, body: MissionCreate) -> Preview:
        """Plan ``body`` as :meth:`create_mission` would, with the same planner cache, but store
        nothing and fly nothing. One preview plans at a time (a second is refused at once)."""
        if self.preview_lock.locked():
            raise PreviewBusyError("a preview is being planned; retry when it is done")
        async with self.preview_lock:
            views = self.fleet.vehicles()
            on_link = _on_link(views)
            if body.vehicles is not None:
                sysids = list(body.vehicles)
            else:
                sysids = on_link[: body.n_vehicles] if body.n_vehicles else on_link
                if not sysids:
                    sysids = list(range(1, (body.n_vehicles or 4) + 1))
            planner_name = body.planner or self.planners.default_planner
            scenario, lat, lon = scenario_from_request(
                body, n_uav=len(sysids), settings=self.settings
            )
            run = MissionRun(
                mission_id="",
                scenario=scenario,
                origin=GeoOrigin(lat, lon),
                planner_name=planner_name,
            )
            for k, sysid in enumerate(sysids):
                run.uavs[sysid] = UavTrack(sysid=sysid, slot=k)
            state, roster = run.swarm_state({s: v for s, v in views.items() if s in run.uavs})
            self.planners.get(planner_name, scenario)  # loaded before the clock starts
            t0 = time.perf_counter()
            plan = await self.planners.plan(planner_name, scenario, state)
            plan_s = time.perf_counter() - t0
            return Preview(
                planner=planner_name,
                scenario=scenario,
                origin=(lat, lon),
                roster=roster,
                on_link=[s for s in sysids if s in on_link],
                plan=plan.to_json(),
                plan_s=plan_s,
            )
