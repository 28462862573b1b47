"""The closed loop: plan, upload, fly, watch telemetry, replan on joins and leaves.

:class:`ControlCenter` owns the running missions; each active mission is a
:class:`~api.run.MissionRun`, which turns telemetry into visits, served demand and energy.

A vehicle joining (new heartbeat), leaving (heartbeat lost, low battery, an RTL or landing we
did not ask for) or finishing is an event; joins and leaves replan from the observed state and
upload the new missions to every vehicle in the air at once. Every decision is written to the
mission's event log with its reason, and progress is written to the database on every visit,
so a restarted service resumes from where it stopped (:meth:`ControlCenter.resume`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from sqlalchemy.engine import Engine
from sqlmodel import Session

from api import crud
from api.config import Settings
from api.fleet import ARM_READY_TIMEOUT_S, Fleet, FleetEvent, FleetEventKind, VehicleView
from api.homing import HomeKeeper
from api.hub import Hub
from api.models import Mission, MissionState, utcnow
from api.problems import Problem
from api.run import MissionRun, UavTrack, scenario_from_request
from api.schemas import MissionCreate
from mavlink_bridge.geodesy import GeoOrigin
from sim.config import Scenario, parse_scenario
from sim.errors import SwarmplanError

__all__ = ["ControlCenter", "Preview"]

log = logging.getLogger(__name__)

_TICK_S = 0.1
_UPLOAD_TIMEOUT_S = 8.0
_COMMAND_TIMEOUT_S = 8.0


@dataclass(frozen=True)
class Preview:
    """A plan made by :meth:`ControlCenter.preview`: nothing stored, nothing flown."""

    planner: str
    scenario: Scenario
    origin: tuple[float, float]  #: (lat, lon) of the area's south-west corner
    roster: dict[int, int]  #: sysid -> the planner's slot
    on_link: list[int]  #: the roster's vehicles that are on the link now
    plan: dict[str, Any]  #: the planner's plan JSON (cells per slot, ``predicted``)
    plan_s: float  #: wall time of the planning


# ---------------------------------------------------------------------------------- the center
class ControlCenter:
    """Runs missions on a :class:`~api.fleet.Fleet` (see the module docstring).

    :param settings: the service settings.
    :param engine: the database engine.
    :param fleet: the vehicles.
    """

    def __init__(self, *, settings: Settings, engine: Engine, fleet: Fleet) -> None:
        self.settings = settings
        self.engine = engine
        self.fleet = fleet
        self.hub = Hub()
        self.runs: dict[str, MissionRun] = {}
        self.default_planner = settings.planner
        self.planner_note = ""
        self._planners: dict[tuple[str, str], Any] = {}
        self._tasks: set[asyncio.Task[Any]] = set()
        self._loops: list[asyncio.Task[Any]] = []
        self._started = False
        self.counters = {"replans": 0, "uploads": 0, "events": 0}
        self.last_replan_latency_s: float | None = None
        self.emulator: Any = None  # set by the lifespan when the built-in emulator runs
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="swarmplan-db")
        self._loop: asyncio.AbstractEventLoop | None = None
        self._area: MissionRun | None = None
        self._homes_of: dict[str, HomeKeeper] = {}
        #: mission id -> {sysid: action} of the vehicles an operator took out of the swarm
        self._operated: dict[str, dict[int, str]] = {}
        self._preview_lock = asyncio.Lock()
        #: one plan at a time per planner object (planners keep a frame's moves on themselves)
        self._plan_locks: dict[int, threading.Lock] = {}

    # -- lifecycle
    def load_planner(self) -> str:
        """Load the default planner for the paper's scenario (checkpoints are read here); fall
        back to ``settings.fallback_planner`` with a logged reason when it cannot be loaded."""
        from planner.base import planner_names

        names = planner_names()
        for name in (self.settings.planner, self.settings.fallback_planner):
            if name not in names:
                self.planner_note = f"planner {name!r} is not available (known: {', '.join(names)})"
                log.warning(self.planner_note)
                continue
            try:
                self._planner(name, Scenario())
            except Exception as err:  # a missing or broken checkpoint must not stop the service
                self.planner_note = f"planner {name!r} failed to load: {err}"
                log.warning(self.planner_note)
                continue
            self.default_planner = name
            return name
        raise SwarmplanError(
            f"no planner can be loaded: {self.planner_note}; set SWARMPLAN_PLANNER to one of "
            f"{', '.join(names)}"
        )

    def _planner(self, name: str, scenario: Scenario) -> Any:
        from planner.base import get_planner

        key = (name, scenario.model_dump_json())
        p = self._planners.get(key)
        if p is None:
            kwargs: dict[str, Any] = {}
            if self.settings.policy_checkpoint is not None and name == self.settings.planner:
                kwargs["checkpoint"] = self.settings.policy_checkpoint
            try:
                p = get_planner(name, scenario, **kwargs)
            except TypeError:
                p = get_planner(name, scenario)
            if len(self._planners) > 32:
                self._planners.clear()
                self._plan_locks.clear()
            self._planners[key] = p
        return p

    def _plan_with(self, planner: Any, state: Any) -> Any:
        """``planner.plan(state)`` (in a worker thread), never twice at once on one planner: a
        preview, a new mission and a replan may share a cached planner, which keeps the frame
        it solved on itself (pomo, exact)."""
        lock = self._plan_locks.setdefault(id(planner), threading.Lock())
        with lock:
            return planner.plan(state)

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        await self.fleet.start()
        self._loops = [
            asyncio.create_task(self._event_loop(), name="control-events"),
            asyncio.create_task(self._tick_loop(), name="control-tick"),
            asyncio.create_task(self._telemetry_loop(), name="control-ws"),
        ]
        self._started = True
        self._spawn(self.resume(), name="control-resume")

    async def close(self) -> None:
        tasks = list(self._loops) + list(self._tasks)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self._tasks.clear()
        self._loops.clear()
        for run in list(self.runs.values()):
            self._save(run)
        await asyncio.get_running_loop().run_in_executor(
            self._writer, lambda: None
        )  # drain the writes
        self._writer.shutdown(wait=True)
        await self.fleet.close()

    def _spawn(self, coro: Any, *, name: str) -> asyncio.Task[Any]:
        task = asyncio.create_task(coro, name=name)
        self._tasks.add(task)

        def _done(t: asyncio.Task[Any]) -> None:
            self._tasks.discard(t)
            if not t.cancelled() and t.exception() is not None:
                log.error("task %s failed: %r", name, t.exception(), exc_info=t.exception())

        task.add_done_callback(_done)
        return task

    # -- events and persistence
    # The event loop never waits on the database: every write goes, in order, to one writer
    # thread (``_later``), and reads the loop needs are awaited on that same thread (``_db``),
    # so they see every write queued before them.
    async def _db(self, fn: Any, /, **kwargs: Any) -> Any:
        def call() -> Any:
            with Session(self.engine, expire_on_commit=False) as s:
                return fn(session=s, **kwargs)

        return await asyncio.get_running_loop().run_in_executor(self._writer, call)

    def _later(self, fn: Any, /, **kwargs: Any) -> None:
        def call() -> None:
            try:
                with Session(self.engine, expire_on_commit=False) as s:
                    fn(session=s, **kwargs)
            except Exception:
                log.exception("database write %s failed", getattr(fn, "__name__", fn))

        self._writer.submit(call)

    def event(
        self,
        kind: str,
        reason: str = "",
        *,
        mission_id: str | None = None,
        sysid: int | None = None,
        **data: Any,
    ) -> None:
        """Log a decision or an observation in the mission's event log (and on /ws once stored)."""
        self.counters["events"] += 1
        log.info("event %s mission=%s sysid=%s: %s", kind, mission_id, sysid, reason)
        loop = self._loop

        def write(*, session: Session) -> None:
            ev = crud.add_event(
                session=session,
                kind=kind,
                reason=reason,
                mission_id=mission_id,
                sysid=sysid,
                data=data,
            )
            msg = {"type": "event", "event": crud.event_public(ev).model_dump(mode="json")}
            if loop is not None and not loop.is_closed():
                with contextlib.suppress(RuntimeError):
                    loop.call_soon_threadsafe(self.hub.publish, msg)

        self._later(write)

    def _save(self, run: MissionRun, **fields: Any) -> None:
        self._later(
            crud.update_mission, mission_id=run.mission_id, progress=run.to_progress(), **fields
        )

    def _bump(self, run: MissionRun, *, replans: int = 0, uploads: int = 0) -> None:
        progress = run.to_progress()

        def write(*, session: Session) -> None:
            m = crud.get_mission(session=session, mission_id=run.mission_id)
            if m is not None:
                crud.update_mission(
                    session=session,
                    mission_id=run.mission_id,
                    replans=m.replans + replans,
                    uploads=m.uploads + uploads,
                    progress=progress,
                )

        self._later(write)
        self.counters["replans"] += replans
        self.counters["uploads"] += uploads

    def _homes(self, run: MissionRun) -> HomeKeeper:
        """The mission's :class:`~api.homing.HomeKeeper` (every vehicle ends on the ground)."""
        keeper = self._homes_of.get(run.mission_id)
        if keeper is None:
            mid = run.mission_id

            def event(kind: str, reason: str = "", **data: Any) -> None:
                self.event(kind, reason, mission_id=mid, **data)

            keeper = HomeKeeper(fleet=self.fleet, event=event, command_timeout_s=_COMMAND_TIMEOUT_S)
            self._homes_of[mid] = keeper
        return keeper

    def active_run(self) -> MissionRun | None:
        return next(iter(self.runs.values()), None)

    # -- creating and starting missions
    async def create_mission(
        self, body: MissionCreate, *, idempotency_key: str | None
    ) -> tuple[Mission, bool]:
        """Plan and store a mission (and start it when ``body.start``); returns (mission,
        created). A repeated ``Idempotency-Key`` with the same body returns the stored mission."""
        raw = body.model_dump(mode="json")
        h = crud.request_hash(raw)
        if idempotency_key:
            rec = await self._db(crud.find_idempotent, key=idempotency_key)
            if rec is not None:
                if rec.request_hash != h:
                    raise Problem(
                        422,
                        "this Idempotency-Key was used with a different body; use a new key",
                        slug="idempotency-key-reused",
                    )
                m = await self._db(crud.get_mission, mission_id=rec.mission_id)
                if m is not None:
                    return m, False
        views = self.fleet.vehicles()
        on_link = sorted(s for s, v in views.items() if v.healthy)
        if body.vehicles is not None:
            sysids = list(body.vehicles)
            missing = [s for s in sysids if s not in on_link]
            if body.start and missing:
                raise Problem(
                    409,
                    f"vehicles {missing} are not on the link (on the link: {on_link or 'none'})",
                    slug="vehicles-unavailable",
                )
        elif body.start:
            sysids = on_link[: body.n_vehicles] if body.n_vehicles else on_link
            if not sysids:
                raise Problem(
                    409,
                    "no vehicle is on the link; start the emulator (swarmplan serve --emulate N) "
                    "or connect autopilots",
                    slug="vehicles-unavailable",
                )
            if body.n_vehicles and len(sysids) < body.n_vehicles:
                raise Problem(
                    409,
                    f"n_vehicles is {body.n_vehicles} but only {len(sysids)} are on the link",
                    slug="vehicles-unavailable",
                )
        else:
            sysids = on_link[: body.n_vehicles] if body.n_vehicles else on_link
            if not sysids:
                sysids = list(range(1, (body.n_vehicles or 4) + 1))
        if body.start and self.runs:
            busy = next(iter(self.runs))
            raise Problem(
                409, f"mission {busy} is still flying; abort it or wait for it to end", slug="busy"
            )
        planner_name = body.planner or self.default_planner
        scenario, lat, lon = scenario_from_request(body, n_uav=len(sysids), settings=self.settings)
        origin = GeoOrigin(lat, lon)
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
            origin=origin,
            planner_name=planner_name,
            adopt_joiners=body.vehicles is None,
        )
        for k, sysid in enumerate(sysids):
            run.uavs[sysid] = UavTrack(sysid=sysid, slot=k)
        state, roster = run.swarm_state(views)
        planner = self._planner(planner_name, scenario)
        plan = await asyncio.to_thread(self._plan_with, planner, state)
        plan_json = plan.to_json()
        run.apply_plan(plan_json, roster, 0)
        mission.progress = run.to_progress()
        mission = await self._db(
            crud.save_new_mission,
            mission=mission,
            plan=plan_json,
            roster=roster,
            idempotency_key=idempotency_key,
            reason=f"initial plan by {planner_name} for {len(roster)} UAVs",
        )
        self.hub.publish({"type": "mission", "id": mission.id, "state": mission.state})
        for ev in await self._db(
            crud.list_events, mission_id=mission.id, limit=1
        ):  # the "planned" event
            self.hub.publish(
                {"type": "event", "event": crud.event_public(ev).model_dump(mode="json")}
            )
        if body.start:
            await self.start_mission(mission.id, run=run)
            mission = await self._db(crud.get_mission, mission_id=mission.id) or mission
        return mission, True

    async def start_mission(self, mission_id: str, *, run: MissionRun | None = None) -> None:
        """Upload and fly a planned mission (in the background; the state says how it goes)."""
        if self.runs and mission_id not in self.runs:
            raise Problem(409, f"mission {next(iter(self.runs))} is still flying", slug="busy")
        m = await self._db(crud.get_mission, mission_id=mission_id)
        if m is None:
            raise Problem(404, f"no mission {mission_id}", slug="not-found")
        if m.state != MissionState.PLANNED:
            raise Problem(
                409,
                f"mission {mission_id} is {m.state}; only a planned mission can start",
                slug="bad-state",
            )
        if self.runs and mission_id not in self.runs:
            raise Problem(409, f"mission {next(iter(self.runs))} is still flying", slug="busy")
        if run is None:
            run = self._run_from_row(m)
        self.runs[mission_id] = run
        await self._db(
            crud.update_mission,
            mission_id=mission_id,
            state=MissionState.UPLOADING.value,
            reason="uploading the missions",
            started_at=utcnow(),
        )
        run.started_wall = time.monotonic()
        self.event("uploading", f"uploading {len(run.active())} missions", mission_id=mission_id)
        self._spawn(self._launch(run), name=f"launch-{mission_id}")

    def _run_from_row(self, m: Mission) -> MissionRun:
        run = MissionRun(
            mission_id=m.id,
            scenario=parse_scenario(m.scenario),
            origin=GeoOrigin(m.origin_lat, m.origin_lon),
            planner_name=m.planner,
        )
        run.load_progress(m.progress)
        return run

    async def _launch(self, run: MissionRun) -> None:
        t0 = time.monotonic()
        async with run.lock:
            rec = await self._db(crud.latest_plan, mission_id=run.mission_id)
            assert rec is not None
            ok = await self._upload_and_fly(
                run, rec.plan, [t.sysid for t in run.active()], reason="initial plan"
            )
        if not ok:
            self._finish(run, MissionState.FAILED, "no vehicle accepted its mission")
            return
        self._save(run, state=MissionState.FLYING.value, reason="flying")
        self.event(
            "flying",
            f"{len(run.active())} vehicles flying",
            mission_id=run.mission_id,
            latency_s=round(time.monotonic() - t0, 3),
        )

    async def _upload_and_fly(
        self, run: MissionRun, plan_json: dict[str, Any], sysids: list[int], *, reason: str
    ) -> bool:
        """Upload to every listed vehicle at once, then start each; vehicles that fail are
        dropped from the roster (an event each). Returns whether at least one flies."""
        views = self.fleet.vehicles()

        async def one(sysid: int) -> None:
            t = run.uavs[sysid]
            v = views.get(sysid)
            airborne = bool(v is not None and v.in_air and t.state == "flying")
            n = await asyncio.wait_for(
                self.fleet.upload(
                    sysid,
                    plan_json=plan_json,
                    uav_id=t.slot,
                    origin=(run.origin.lat_deg, run.origin.lon_deg),
                    scenario=run.scenario,
                    airborne=airborne,
                ),
                _UPLOAD_TIMEOUT_S,
            )
            fly_bound_s = _COMMAND_TIMEOUT_S + (0.0 if airborne else ARM_READY_TIMEOUT_S)
            await asyncio.wait_for(self.fleet.fly(sysid, airborne=airborne), fly_bound_s)
            t.state = "flying"
            return n

        results = await asyncio.gather(*(one(s) for s in sysids), return_exceptions=True)
        uploaded = 0
        for sysid, res in zip(sysids, results, strict=True):
            if isinstance(res, BaseException):
                if isinstance(res, asyncio.CancelledError):
                    raise res
                run.uavs[sysid].state = "left"
                self.event(
                    "upload_failed",
                    f"vehicle {sysid}: {res or type(res).__name__}; dropped from the swarm",
                    mission_id=run.mission_id,
                    sysid=sysid,
                )
            else:
                uploaded += 1
        self._bump(run, uploads=uploaded)
        return uploaded > 0

    # -- preview
    async def preview(self, body: MissionCreate) -> Preview:
        """Plan ``body`` as :meth:`create_mission` would, with the same planner cache, but store
        nothing and fly nothing. One preview plans at a time (a second is a 429)."""
        if self._preview_lock.locked():
            raise Problem(
                429,
                "a preview is being planned; retry when it is done",
                slug="preview-busy",
                headers={"Retry-After": "1"},
            )
        async with self._preview_lock:
            views = self.fleet.vehicles()
            on_link = sorted(s for s, v in views.items() if v.healthy)
            if body.vehicles is not None:
                sysids = list(body.vehicles)
            else:
                sysids = on_link[: body.n_vehicles] if body.n_vehicles else on_link
                if not sysids:
                    sysids = list(range(1, (body.n_vehicles or 4) + 1))
            planner_name = body.planner or self.default_planner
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
            planner = self._planner(planner_name, scenario)
            t0 = time.perf_counter()
            plan = await asyncio.to_thread(self._plan_with, planner, state)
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

    # -- operator commands to one vehicle
    async def command_vehicle(self, sysid: int, action: str) -> dict[str, Any]:
        """Send ``action`` (rtl, land, hold) to vehicle ``sysid`` and answer its COMMAND_ACK.

        A vehicle of the flying mission whose command is accepted leaves the swarm (its targets
        are replanned for the others) and is the operator's: after ``rtl`` or ``land`` the home
        keeper follows it until it has landed but never commands it; after ``hold`` it is handed
        to the operator (the keeper leaves it alone; abort still brings it home). The same
        applies to a vehicle the keeper was bringing home."""
        from mavlink_bridge.errors import CommandDeniedError, CommandResult

        views = self.fleet.vehicles()
        if sysid not in views:
            raise Problem(
                404,
                f"no vehicle {sysid} on the link (on the link: {sorted(views) or 'none'})",
                slug="not-found",
            )
        send = getattr(self.fleet, "command", None)
        if send is None:
            raise Problem(
                501,
                f"the link {self.fleet.description} takes no vehicle commands",
                slug="unsupported",
            )
        try:
            await asyncio.wait_for(send(sysid, action), 2 * _COMMAND_TIMEOUT_S)
        except CommandDeniedError as err:
            result = (
                err.result.name if isinstance(err.result, CommandResult) else f"CODE_{err.result}"
            )
            self.event(
                "operator_command",
                f"vehicle {sysid} refused {action}: MAV_RESULT_{result}",
                mission_id=self._mission_of(sysid),
                sysid=sysid,
                action=action,
                result=result,
            )
            return {
                "sysid": sysid,
                "action": action,
                "accepted": False,
                "result": result,
                "detail": str(err),
                "mission_id": self._mission_of(sysid),
            }
        except TimeoutError as err:
            raise Problem(
                504,
                f"vehicle {sysid} did not acknowledge {action}: {err or 'no COMMAND_ACK'}",
                slug="command-timeout",
            ) from None
        except LookupError:
            raise Problem(404, f"no vehicle {sysid} on the link", slug="not-found") from None
        mission_id = self._mission_of(sysid)
        effect = await self._operator_took(sysid, action)
        self.event(
            "operator_command",
            f"vehicle {sysid} accepted {action}" + (f"; {effect}" if effect else ""),
            mission_id=mission_id,
            sysid=sysid,
            action=action,
            result="ACCEPTED",
        )
        return {
            "sysid": sysid,
            "action": action,
            "accepted": True,
            "result": "ACCEPTED",
            "detail": effect or f"vehicle {sysid}: {action} accepted",
            "mission_id": mission_id,
        }

    def _mission_of(self, sysid: int) -> str | None:
        run = self.active_run()
        return run.mission_id if run is not None and sysid in run.uavs else None

    async def _operator_took(self, sysid: int, action: str) -> str:
        """The mission's side of an accepted operator command (see :meth:`command_vehicle`)."""
        run = self.active_run()
        if run is None or sysid not in run.uavs:
            return ""
        mid = run.mission_id
        t = run.uavs[sysid]
        self._operated.setdefault(mid, {})[sysid] = action
        homes = self._homes(run)
        what = {"rtl": "returns to launch", "land": "lands", "hold": "holds"}[action]
        if action == "hold":
            homes.hand_over(sysid, "the operator holds it")
        else:
            homes.follow(sysid, f"the operator commanded {action.upper()}")
        if t.state not in ("flying", "waiting"):
            return f"it {what} on the operator's command"
        t.state = "left"
        self._save(run)
        self.event(
            "left",
            f"vehicle {sysid} left the swarm: the operator commanded {action}; replan its targets",
            mission_id=mid,
            sysid=sysid,
            action=action,
        )
        if run.active():
            self._spawn(
                self.replan(run, f"vehicle {sysid} left (operator {action})"),
                name=f"replan-{mid}",
            )
        else:
            self._check_done(run)
        return f"it left the swarm and {what}; its targets are replanned"

    # -- replanning
    async def replan(self, run: MissionRun, reason: str, *, t_event: float | None = None) -> None:
        t0 = t_event or time.monotonic()
        async with run.lock:
            if run.mission_id not in self.runs:
                return
            active = run.active()
            if not active:
                return
            views = self.fleet.vehicles()
            retasked = []
            for (
                t
            ) in run.uavs.values():  # vehicles done with their part but still up may be re-tasked
                v = views.get(t.sysid)
                if t.state == "finished" and v is not None and v.in_air and v.healthy:
                    t.state = "flying"
                    retasked.append(t)
            state, roster = run.swarm_state(views)
            planner = self._planner(run.planner_name, run.scenario)
            plan = await asyncio.to_thread(self._plan_with, planner, state)
            plan_json = plan.to_json()
            base = state.slot
            run.apply_plan(plan_json, roster, base)
            self._later(
                crud.add_plan,
                mission_id=run.mission_id,
                version=run.plan_version,
                reason=reason,
                plan=plan_json,
                roster=roster,
                base_slot=base,
            )
            self._bump(run, replans=1)
            idle = {
                s for s in roster if len(set(run.uavs[s].plan_cells)) <= 1
            }  # the plan has no move for it
            for t in retasked:
                if t.sysid in idle:  # it is on its way home already: leave it be
                    t.state = "finished"
                else:
                    self._homes(run).forget(t.sysid)  # it has work again
            for s in (
                idle
            ):  # no work and on the ground: nothing to fly (a go-home mission would take off)
                v = views.get(s)
                if run.uavs[s].state == "waiting" and (v is None or not v.in_air):
                    run.uavs[s].state = "finished"
            send = [s for s in roster if run.uavs[s].state != "finished"]
            self.event(
                "replanned",
                reason,
                mission_id=run.mission_id,
                version=run.plan_version,
                n_uav=len(roster),
                slot=base,
                decision_ms=round(plan.decision_ms, 3),
                predicted=plan_json.get("predicted", {}),
                upload_to=send,
            )
            if not send:
                return
            ok = await self._upload_and_fly(run, plan_json, send, reason=reason)
            for s in send:  # an empty mission (return home): its part is done, once it has landed
                if s in idle and run.uavs[s].state == "flying":
                    run.uavs[s].state = "finished"
                    self._homes(run).send_home(s, "the new plan has no work for it")
            latency = time.monotonic() - t0
            self.last_replan_latency_s = latency
            self.event(
                "uploaded" if ok else "upload_failed",
                f"new missions for plan v{run.plan_version}",
                mission_id=run.mission_id,
                vehicles=sorted(send),
                latency_s=round(latency, 3),
            )
        self._check_done(run)

    # -- abort
    async def abort(self, mission_id: str, *, reason: str = "aborted by the operator") -> Mission:
        m = await self._db(crud.get_mission, mission_id=mission_id)
        if m is None:
            raise Problem(404, f"no mission {mission_id}", slug="not-found")
        if m.state in (MissionState.COMPLETED, MissionState.ABORTED, MissionState.FAILED):
            raise Problem(409, f"mission {mission_id} is already {m.state}", slug="bad-state")
        run = self.runs.get(mission_id)
        if run is None:
            run = self._run_from_row(m)
        sysids = [t.sysid for t in run.uavs.values() if t.state in ("flying", "waiting")]
        held = self._operated.get(mission_id, {})
        sysids += [s for s, a in held.items() if a == "hold" and s not in sysids]  # home too
        results = await asyncio.gather(
            *(asyncio.wait_for(self.fleet.return_to_launch(s), _COMMAND_TIMEOUT_S) for s in sysids),
            return_exceptions=True,
        )
        rtl = [s for s, r in zip(sysids, results, strict=True) if not isinstance(r, BaseException)]
        for t in run.uavs.values():
            if t.state in ("flying", "waiting"):
                t.state = "finished"
        self._finish(run, MissionState.ABORTED, reason, rtl=rtl)
        return await self._db(crud.get_mission, mission_id=mission_id) or m

    def _finish(self, run: MissionRun, state: MissionState, reason: str, **data: Any) -> None:
        self.runs.pop(run.mission_id, None)
        self._homes_of.pop(run.mission_id, None)
        self._operated.pop(run.mission_id, None)
        self._save(run, state=state.value, reason=reason, finished_at=utcnow())
        met = run.metrics()
        self.event(
            state.value,
            reason,
            mission_id=run.mission_id,
            **data,
            **{k: round(v, 4) for k, v in met.items()},
        )
        self.hub.publish({"type": "mission", "id": run.mission_id, "state": state.value})

    def _check_done(self, run: MissionRun) -> None:
        if run.mission_id not in self.runs or run.lock.locked():
            return
        states = [t.state for t in run.uavs.values()]
        if any(s in ("flying", "waiting") for s in states):
            return
        if self._homes(run).pending(set(run.uavs)):
            return  # a vehicle is still on its way home
        if "finished" in states:
            self._finish(
                run,
                MissionState.COMPLETED,
                "every vehicle finished its mission and is on the ground "
                "(or was handed to the operator)",
            )
        else:
            self._finish(run, MissionState.FAILED, "every vehicle left the swarm before finishing")

    # -- the loops
    async def _event_loop(self) -> None:
        while True:
            ev = await self.fleet.next_event()
            try:
                await self._on_fleet_event(ev)
            except Problem as err:
                log.warning("fleet event %s: %s", ev, err.detail)
            except Exception:
                log.exception("fleet event %s failed", ev)

    async def _on_fleet_event(self, ev: FleetEvent) -> None:
        t_event = time.monotonic()
        run = self.active_run()
        mid = run.mission_id if run else None
        if run is None:
            verb = {
                FleetEventKind.JOINED: "is on the link",
                FleetEventKind.REJOINED: "is back on the link",
                FleetEventKind.LEFT: "left the link",
                FleetEventKind.FINISHED: "finished its mission",
            }[ev.kind]
            why = f": {ev.reason}" if ev.reason else ""
            self.event(
                ev.kind.value,
                f"vehicle {ev.sysid} {verb}{why} (no mission is flying)",
                sysid=ev.sysid,
                **ev.data,
            )
            return
        t = run.uavs.get(ev.sysid)
        if ev.kind in (FleetEventKind.JOINED, FleetEventKind.REJOINED):
            if t is not None and t.state in ("flying", "waiting"):
                self.event(
                    ev.kind.value,
                    f"vehicle {ev.sysid} is back on the link; it keeps its mission",
                    mission_id=mid,
                    sysid=ev.sysid,
                )
                return
            if ev.sysid in self._operated.get(run.mission_id, {}):
                self.event(
                    ev.kind.value,
                    f"vehicle {ev.sysid} is back on the link; the operator has it "
                    "(not part of this mission any more)",
                    mission_id=mid,
                    sysid=ev.sysid,
                )
                return
            if not run.adopt_joiners and t is None:
                self.event(
                    ev.kind.value,
                    f"vehicle {ev.sysid} joined the link; not part of this mission",
                    mission_id=mid,
                    sysid=ev.sysid,
                )
                return
            slot = run.free_slot()
            self._homes(run).forget(ev.sysid)
            if t is None:
                run.uavs[ev.sysid] = UavTrack(sysid=ev.sysid, slot=slot)
            else:
                t.state, t.slot, t.cell, t.last_xy = "waiting", slot, -1, None
            self.event(
                ev.kind.value,
                f"vehicle {ev.sysid} joined the swarm (slot {slot}): replan to share the work",
                mission_id=mid,
                sysid=ev.sysid,
                slot=slot,
            )
            await self.replan(run, f"vehicle {ev.sysid} joined", t_event=t_event)
        elif ev.kind is FleetEventKind.LEFT:
            if t is None or t.state not in ("flying", "waiting"):
                self.event("left", ev.reason, mission_id=mid, sysid=ev.sysid)
                return
            t.state = "left"
            self._save(run)
            self.event(
                "left",
                f"vehicle {ev.sysid} left the swarm: {ev.reason or 'lost'}; replan its targets",
                mission_id=mid,
                sysid=ev.sysid,
            )
            homes = self._homes(run)
            if ev.reason == "heartbeat_lost":
                homes.hand_over(
                    ev.sysid, "its link is lost (its own GCS-loss failsafe should bring it home)"
                )
            elif ev.reason == "low_battery":
                homes.send_home(
                    ev.sysid, "it left on a low battery"
                )  # RTL commanded, not left to its failsafe
            else:
                homes.send_home(
                    ev.sysid, f"it left the swarm ({ev.reason}) and is flying home on its own"
                )
            if run.active():
                await self.replan(
                    run, f"vehicle {ev.sysid} left ({ev.reason or 'lost'})", t_event=t_event
                )
            self._check_done(run)
        elif ev.kind is FleetEventKind.FINISHED:
            if t is None or t.state != "flying":
                return
            t.state = "finished"
            self._save(run)
            self.event(
                "finished",
                f"vehicle {ev.sysid} finished its mission",
                mission_id=mid,
                sysid=ev.sysid,
                visits=len(t.track),
            )
            unmet = int(run.remaining.sum())
            uncovered = int((~run.covered).sum())
            flying = [u.sysid for u in run.uavs.values() if u.state == "flying"]
            if (unmet or uncovered) and flying and run.finish_replans < 2 * len(run.uavs):
                run.finish_replans += 1
                await self.replan(
                    run,
                    f"vehicle {ev.sysid} finished with {unmet} demand unmet and {uncovered} "
                    "cells unvisited: share what is left",
                    t_event=t_event,
                )
            else:
                why = (
                    "nothing left to serve"
                    if not (unmet or uncovered)
                    else (
                        "no other vehicle is flying"
                        if not flying
                        else "finish replans exhausted for this mission"
                    )
                )
                self.event(
                    "no_replan",
                    f"vehicle {ev.sysid} finished; no replan: {why}",
                    mission_id=mid,
                    sysid=ev.sysid,
                )
            if t.state == "finished":
                v = self.fleet.vehicles().get(ev.sysid)
                if v is None or v.armed or v.in_air:
                    self._homes(run).send_home(ev.sysid, "its work is done")
            self._check_done(run)

    async def _tick_loop(self) -> None:
        while True:
            await asyncio.sleep(_TICK_S)
            try:
                self._tick()
            except Exception:
                log.exception("control tick failed")

    def _tick(self) -> None:
        if not self.runs:
            return
        views = self.fleet.vehicles()
        for run in list(self.runs.values()):
            changed = False
            for t in run.uavs.values():
                v = views.get(t.sysid)
                if v is None:
                    continue
                if run.observe(t, v):
                    changed = True
                if (
                    t.state == "flying"
                    and t.airborne_seen
                    and not run.lock.locked()
                    and not v.in_air
                    and not v.armed
                    and t.plan_index >= len(t.plan_cells) - 1
                ):
                    t.state = "finished"
                    changed = True
                    self.event(
                        "finished",
                        f"vehicle {t.sysid} landed at the end of its mission",
                        mission_id=run.mission_id,
                        sysid=t.sysid,
                        visits=len(t.track),
                    )
            if self._homes(run).step(
                views, lambda c, s=run.mission_id: self._spawn(c, name=f"home-{s}")
            ):
                changed = True
            if changed:
                self._save(run)
                self.hub.publish(
                    {
                        "type": "progress",
                        "mission_id": run.mission_id,
                        **run.metrics(),
                        "visits": run.visits.tolist(),
                        "remaining": run.remaining.tolist(),
                    }
                )
                self._check_done(run)
            if (
                run.mission_id in self.runs
                and time.monotonic() - run.started_wall > self.settings.mission_timeout_s
            ):
                self._finish(
                    run,
                    MissionState.FAILED,
                    f"mission ran past {self.settings.mission_timeout_s} s",
                )

    async def _telemetry_loop(self) -> None:
        period = 1.0 / self.settings.telemetry_ws_hz
        while True:
            await asyncio.sleep(period)
            if not self.hub._subs:
                continue
            try:
                self.hub.publish(
                    {
                        "type": "telemetry",
                        "vehicles": [
                            self.vehicle_public(v) for v in self.fleet.vehicles().values()
                        ],
                    }
                )
            except Exception:
                log.exception("telemetry frame failed")

    def _default_area(self) -> MissionRun:
        """The paper's area at the home position: the cells of vehicles when no mission flies."""
        if self._area is None:
            self._area = MissionRun(
                mission_id="",
                scenario=Scenario(),
                origin=GeoOrigin(self.settings.home_lat, self.settings.home_lon),
                planner_name=self.default_planner,
            )
        return self._area

    def vehicle_public(self, v: VehicleView) -> dict[str, Any]:
        run = self.active_run()
        cell = None
        mission_id = None
        if (
            run is not None
            and v.sysid in run.uavs
            and run.uavs[v.sysid].state in ("flying", "waiting")
        ):
            mission_id = run.mission_id
        area = run if run is not None else self._default_area()
        if v.lat_deg is not None and v.lon_deg is not None:
            x, y = area.local(v.lat_deg, v.lon_deg)
            if 0 <= x <= area.scenario.area.width_m and 0 <= y <= area.scenario.area.height_m:
                cell = list(area.rc(area.cell_at(x, y)))
        heading = v.heading_deg
        return {
            "sysid": v.sysid,
            "heading_deg": heading,
            "lat": v.lat_deg,
            "lon": v.lon_deg,
            "relative_alt_m": v.relative_alt_m,
            "cell": cell,
            "battery_fraction": v.battery_fraction,
            "mode": v.mode,
            "armed": v.armed,
            "link_healthy": v.healthy,
            "last_heartbeat_s": v.last_heartbeat_s,
            "mission_id": mission_id,
            "msgs_received": v.msgs_received,
            "msgs_lost": v.msgs_lost,
            "ready": v.ready,
            "not_ready_reason": v.not_ready_reason,
            "position_estimated": v.position_estimated,
        }

    # -- restart
    async def resume(self) -> None:
        """Reconcile missions that were uploading or flying when the service stopped: wait for
        their vehicles (bounded), download each vehicle's mission, compare it with the stored
        plan, and carry on; vehicles that do not come back are treated as left."""
        rows = await self._db(crud.active_missions)
        for m in rows:
            run = self._run_from_row(m)
            if self.runs:
                self._finish(run, MissionState.FAILED, "another mission resumed first")
                continue
            self.runs[m.id] = run
            run.started_wall = time.monotonic()
            self.event(
                "resumed",
                f"service restarted while the mission was {m.state}; reconciling with the vehicles",
                mission_id=m.id,
            )
            try:
                await self._reconcile(run, m.state)
            except Exception as err:
                log.exception("reconcile of %s failed", m.id)
                self._finish(run, MissionState.FAILED, f"reconcile failed: {err}")

    async def _reconcile(self, run: MissionRun, was: str) -> None:
        want = [t.sysid for t in run.active()]
        deadline = time.monotonic() + self.settings.reconcile_timeout_s
        while time.monotonic() < deadline:
            views = self.fleet.vehicles()
            if all(s in views and views[s].healthy for s in want):
                break
            await asyncio.sleep(0.1)
        views = self.fleet.vehicles()
        need_replan = was != MissionState.FLYING.value
        for sysid in want:
            t = run.uavs[sysid]
            if sysid not in views or not views[sysid].healthy:
                t.state = "left"
                self.event(
                    "left",
                    f"vehicle {sysid} did not come back within {self.settings.reconcile_timeout_s} s",
                    mission_id=run.mission_id,
                    sysid=sysid,
                )
                continue
            try:
                items = await asyncio.wait_for(self.fleet.download(sysid), _UPLOAD_TIMEOUT_S)
            except Exception as err:
                self.event(
                    "reconciled",
                    f"vehicle {sysid}: download failed ({err}); will re-upload",
                    mission_id=run.mission_id,
                    sysid=sysid,
                )
                need_replan = True
                continue
            cells = []
            for lat, lon, _alt in items:
                x, y = run.local(lat, lon)
                if 0 <= x <= run.scenario.area.width_m and 0 <= y <= run.scenario.area.height_m:
                    cells.append(run.cell_at(x, y))
            planned = [c for k, c in enumerate(t.plan_cells) if k == 0 or c != t.plan_cells[k - 1]]
            match = bool(cells) and set(cells) <= set(planned) | {t.cell}
            v = views[sysid]
            self.event(
                "reconciled",
                f"vehicle {sysid}: {len(items)} items on board, "
                f"{'matches' if match else 'differs from'} plan v{run.plan_version}; "
                f"{'in the air' if v.in_air else 'on the ground'}",
                mission_id=run.mission_id,
                sysid=sysid,
                items=len(items),
                matches=match,
                in_air=v.in_air,
            )
            if v.in_air:
                t.state = "flying"
                t.airborne_seen = True
            elif t.airborne_seen and not v.armed:
                t.state = "finished"
            if not match or not v.in_air and t.state == "flying":
                need_replan = True
        if not run.active():
            self._check_done(run)
            return
        self._save(run, state=MissionState.FLYING.value, reason="flying (resumed after a restart)")
        if need_replan:
            await self.replan(
                run, "resumed after a restart: vehicles' missions differ from the plan"
            )
        self._check_done(run)
