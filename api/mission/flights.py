"""The missions in the air: upload and fly, replan, bring home, end.

:class:`Flights` holds the running missions (each a :class:`~api.mission.run.MissionRun`), their home
keepers and the vehicles an operator took out of the swarm. It uploads missions to many
vehicles at once, replans from the observed state, and ends a mission -- ``completed`` only when
every vehicle finished and is on the ground, ``failed`` when every vehicle left.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Coroutine
from typing import Any

from api.config import Settings
from api.errors import PlanTimeoutError
from api.fleet.interface import ARM_READY_TIMEOUT_S, Fleet
from api.hub import Hub
from api.mission.endings import check_done
from api.mission.homing import HomeKeeper
from api.mission.plan_value import idle_waiting, judge_replan
from api.mission.planner_pool import PlannerPool
from api.mission.run import MissionRun, UavState
from api.store import crud
from api.store.mission_store import MissionStore
from api.store.models import Mission, MissionState, utcnow
from sim.config import parse_scenario
from sim.geo import GeoOrigin

__all__ = ["Flights", "Spawn", "UPLOAD_TIMEOUT_S", "COMMAND_TIMEOUT_S", "INTERRUPTED"]

log = logging.getLogger(__name__)

#: bound of one vehicle's mission upload (s)
UPLOAD_TIMEOUT_S = 8.0
#: bound of one command to a vehicle (s)
COMMAND_TIMEOUT_S = 8.0

#: the end of a mission that a restart of the service cut into and that did not get its demand
#: served after it: its figures are the ones observed (issue 12 §5: never 'completed' with demand
#: unmet). Stored as the mission's state (MissionState.INTERRUPTED).
INTERRUPTED = MissionState.INTERRUPTED  #: kept for the parts that import it from here

#: ``spawn(coro, name=...)``: run a coroutine as a background task of the service
Spawn = Callable[..., asyncio.Task[Any]]


class MissionEndedError(Exception):
    """The mission ended (an abort) while a vehicle's upload was under way: it is not flown."""


def run_from_row(m: Mission) -> MissionRun:
    """The live state of a stored mission (its scenario, origin and saved progress)."""
    run = MissionRun(
        mission_id=m.id,
        scenario=parse_scenario(m.scenario),
        origin=GeoOrigin(m.origin_lat, m.origin_lon),
        planner_name=m.planner,
    )
    run.load_progress(m.progress)
    return run


class Flights:
    """The running missions (see the module docstring).

    :param settings: the service settings.
    :param fleet: the vehicles.
    :param store: the database side (event log, progress).
    :param planners: the planners.
    :param hub: the WebSocket fan-out (mission state changes).
    :param spawn: starts a background task.
    """

    def __init__(
        self,
        *,
        settings: Settings,
        fleet: Fleet,
        store: MissionStore,
        planners: PlannerPool,
        hub: Hub,
        spawn: Spawn,
    ) -> None:
        self.settings = settings
        self.fleet = fleet
        self.store = store
        self.planners = planners
        self.hub = hub
        self.spawn = spawn
        self.runs: dict[str, MissionRun] = {}
        #: mission id -> {sysid: action} of the vehicles an operator took out of the swarm
        self.operated: dict[str, dict[int, str]] = {}
        self.last_replan_latency_s: float | None = None
        self._homes_of: dict[str, HomeKeeper] = {}

    def active_run(self) -> MissionRun | None:
        return next(iter(self.runs.values()), None)

    def homes(self, run: MissionRun) -> HomeKeeper:
        """The mission's :class:`~api.mission.homing.HomeKeeper` (every vehicle ends on the ground)."""
        keeper = self._homes_of.get(run.mission_id)
        if keeper is None:
            mid = run.mission_id
            store = self.store

            def event(kind: str, reason: str = "", **data: Any) -> None:
                store.event(kind, reason, mission_id=mid, **data)

            keeper = HomeKeeper(fleet=self.fleet, event=event, command_timeout_s=COMMAND_TIMEOUT_S)
            self._homes_of[mid] = keeper
        return keeper

    def spawn_replan(self, run: MissionRun, reason: str) -> None:
        """Replan in the background (from a caller that must not wait for it)."""
        coro: Coroutine[Any, Any, None] = self.replan(run, reason)
        self.spawn(coro, name=f"replan-{run.mission_id}")

    # -- upload and fly
    async def upload_and_fly(
        self, run: MissionRun, plan_json: dict[str, Any], sysids: list[int], *, reason: str
    ) -> bool:
        """Upload to every listed vehicle at once, then start each; vehicles that fail are
        dropped from the roster (an event each). Returns whether at least one flies."""
        views = self.fleet.vehicles()

        async def one(sysid: int) -> int:
            t = run.uavs[sysid]
            v = views.get(sysid)
            airborne = bool(v is not None and v.in_air and t.state == UavState.FLYING)
            n = await asyncio.wait_for(
                self.fleet.upload(
                    sysid,
                    plan_json=plan_json,
                    uav_id=t.slot,
                    origin=(run.origin.lat_deg, run.origin.lon_deg),
                    scenario=run.scenario,
                    airborne=airborne,
                ),
                UPLOAD_TIMEOUT_S,
            )
            if run.mission_id not in self.runs:  # aborted (or ended) during the upload
                if airborne:  # the upload put it in HOLD, maybe after the abort's RTL: again
                    await asyncio.wait_for(self.fleet.return_to_launch(sysid), COMMAND_TIMEOUT_S)
                raise MissionEndedError(f"mission {run.mission_id} ended before the vehicle flew")
            fly_bound_s = COMMAND_TIMEOUT_S + (0.0 if airborne else ARM_READY_TIMEOUT_S)
            await asyncio.wait_for(self.fleet.fly(sysid, airborne=airborne), fly_bound_s)
            t.state = UavState.FLYING
            return n

        results = await asyncio.gather(*(one(s) for s in sysids), return_exceptions=True)
        uploaded = 0
        dropped: list[int] = []
        for sysid, res in zip(sysids, results, strict=True):
            if isinstance(res, BaseException):
                if isinstance(res, asyncio.CancelledError):
                    raise res
                if isinstance(res, MissionEndedError):
                    continue
                was_flying = run.uavs[sysid].state == UavState.FLYING
                run.uavs[sysid].state = UavState.LEFT
                run.setbacks.append(f"vehicle {sysid}'s upload failed")
                dropped.append(sysid)
                self.store.event(
                    "upload_failed",
                    f"vehicle {sysid}: {res or type(res).__name__}; dropped from the swarm",
                    mission_id=run.mission_id,
                    sysid=sysid,
                )
                v = views.get(sysid)
                if was_flying and v is not None and v.in_air:  # never left hovering up there
                    self.homes(run).send_home(sysid, "its new mission could not be uploaded")
            else:
                uploaded += 1
        self.store.bump(run, uploads=uploaded)
        if dropped and run.active():
            # its targets go to the others, as for any vehicle that leaves (after this replan
            # or launch: the new one waits for run.lock)
            self.spawn_replan(
                run, "; ".join(f"vehicle {s} left (its upload failed)" for s in dropped)
            )
        return uploaded > 0

    # -- replanning
    async def replan(self, run: MissionRun, reason: str, *, t_event: float | None = None) -> None:
        """Plan again from the observed state and upload the new missions to every vehicle
        that has work (one replan at a time per mission: ``run.lock``)."""
        t0 = t_event or time.monotonic()
        async with run.lock:
            if run.mission_id not in self.runs or not run.active():
                return
            views = self.fleet.vehicles()
            retasked = []
            for t in run.uavs.values():  # done with their part but still up: may be re-tasked
                v = views.get(t.sysid)
                if t.state == UavState.FINISHED and v is not None and v.in_air and v.healthy:
                    t.state = UavState.FLYING
                    retasked.append(t)
            state, roster = run.swarm_state(views)
            try:
                plan = await self.planners.plan(run.planner_name, run.scenario, state)
            except Exception as err:  # a planner that times out or crashes: contained
                if not isinstance(err, PlanTimeoutError):
                    log.exception("replan of mission %s failed", run.mission_id)
                why = str(err) or type(err).__name__
                for t in retasked:
                    t.state = UavState.FINISHED
                self.store.event(
                    "replan_failed",
                    f"{reason}: {why}; the plan being flown flies on",
                    mission_id=run.mission_id,
                )
                run.setbacks.append(f"a replan failed ({why})")
                self._idle_waiting_after_failure(run)
                return
            if run.mission_id not in self.runs:
                return  # aborted while planning: send nothing (the abort's RTL stands)
            plan_json = plan.to_json()
            base = state.slot
            judged = judge_replan(
                run, state, roster, plan_json, reason=reason, event=self.store.event
            )
            if judged is None:
                for t in retasked:
                    t.state = UavState.FINISHED
                idle_waiting(run, roster, event=self.store.event)
                self.store.save(run)
                return
            run.apply_plan(plan_json, roster, base)
            self.store.later(
                crud.add_plan,
                mission_id=run.mission_id,
                version=run.plan_version,
                reason=reason,
                plan=plan_json,
                roster=roster,
                base_slot=base,
            )
            self.store.bump(run, replans=1)
            idle = {s for s in roster if len(set(run.uavs[s].plan_cells)) <= 1}  # no move for it
            for t in retasked:
                if t.sysid in idle:  # it is on its way home already: leave it be
                    t.state = UavState.FINISHED
                else:
                    self.homes(run).forget(t.sysid)  # it has work again
            for s in idle:  # no work, on the ground: nothing to fly (a go-home mission takes off)
                v = views.get(s)
                if run.uavs[s].state == UavState.WAITING and (v is None or not v.in_air):
                    run.uavs[s].state = UavState.FINISHED
            send = [s for s in roster if run.uavs[s].state != UavState.FINISHED]
            self.store.event(
                "replanned",
                reason,
                mission_id=run.mission_id,
                version=run.plan_version,
                n_uav=len(roster),
                slot=base,
                decision_ms=round(plan.decision_ms, 3),
                predicted=plan_json.get("predicted", {}),
                predicted_j=round(judged[0], 4),
                flown_plan_j=None if judged[1] is None else round(judged[1], 4),
                predicted_unmet_units=run.predicted_unmet_units,
                upload_to=send,
            )
            if not send:
                return
            ok = await self.upload_and_fly(run, plan_json, send, reason=reason)
            for s in send:  # an empty mission (return home): its part is done, once it has landed
                if s in idle and run.uavs[s].state == UavState.FLYING:
                    run.uavs[s].state = UavState.FINISHED
                    self.homes(run).send_home(s, "the new plan has no work for it")
            latency = time.monotonic() - t0
            self.last_replan_latency_s = latency
            self.store.event(
                "uploaded" if ok else "upload_failed",
                f"new missions for plan v{run.plan_version}",
                mission_id=run.mission_id,
                vehicles=sorted(send),
                latency_s=round(latency, 3),
            )
        self.check_done(run)

    def _idle_waiting_after_failure(self, run: MissionRun) -> None:
        """No new plan: a vehicle waiting on the ground with no route of the plan being flown
        has no work (it would hold the mission open)."""
        idle_waiting(
            run,
            {t.sysid: t.slot for t in run.active()},
            event=self.store.event,
            why="no new plan was made for it",
        )
        self.store.save(run)

    # -- the end
    def finish(self, run: MissionRun, state: str, reason: str, **data: Any) -> None:
        """End the mission in ``state`` (a :class:`~api.store.models.MissionState` or
        :data:`INTERRUPTED`) with its figures as they are (stored, logged, on /ws)."""
        state = str(state)
        self.runs.pop(run.mission_id, None)
        self._homes_of.pop(run.mission_id, None)
        self.operated.pop(run.mission_id, None)
        figures: dict[str, Any] = {k: round(v, 4) for k, v in run.metrics().items()}
        # the event first: a reader that sees the final state sees its event too
        self.store.event(state, reason, mission_id=run.mission_id, **data, **figures)
        self.store.save(run, state=state, reason=reason, finished_at=utcnow())
        self.hub.publish({"type": "mission", "id": run.mission_id, "state": state})

    def check_done(self, run: MissionRun) -> None:
        """End the mission once no vehicle is flying or waiting and none is on its way home
        (:func:`api.mission.endings.check_done`: ``completed`` only with every demand met)."""
        check_done(self, run)
