"""The closed loop: plan, upload, fly, watch telemetry, replan on joins and leaves.

:class:`ControlCenter` is the thin front the routes call; it wires the parts that do the work,
each with one job:

* :class:`~api.store.mission_store.MissionStore` -- the database writer thread, the event log;
* :class:`~api.mission.planner_pool.PlannerPool` -- cached planners, bounded planner calls;
* :class:`~api.mission.launcher.Launcher` -- create, start and preview missions;
* :class:`~api.mission.flights.Flights` -- the running missions: upload and fly, replan, end;
* :class:`~api.mission.decisions.Decisions` -- fleet events to decisions, and the tick;
* :class:`~api.mission.operator_actions.OperatorActions` -- operator commands, abort;
* :class:`~api.mission.reconciler.Reconciler` -- the truth after a restart;
* :class:`~api.fleet.frames.VehicleFrames` -- vehicles as the API shows them, /ws frames.

Each active mission is a :class:`~api.mission.run.MissionRun`, which turns telemetry into visits,
served demand and energy; progress is written to the database on every visit, so a restarted
service resumes from where it stopped (:meth:`ControlCenter.resume`). The parts raise the domain
errors of :mod:`api.errors`; the front answers them as problems (:func:`api.errors.to_problem`).
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Iterator
from typing import Any

from sqlalchemy.engine import Engine

from api.config import Settings
from api.errors import ControlError, to_problem
from api.fleet.frames import VehicleFrames
from api.fleet.interface import Fleet, VehicleView
from api.hub import Hub
from api.mission.decisions import Decisions
from api.mission.flights import Flights
from api.mission.launcher import Launcher, Preview
from api.mission.operator_actions import OperatorActions
from api.mission.planner_pool import PlannerPool
from api.mission.reconciler import Reconciler
from api.mission.run import MissionRun
from api.schemas import MissionCreate
from api.store.mission_store import MissionStore
from api.store.models import Mission
from api.tasks import TaskSet

__all__ = ["ControlCenter", "Preview"]


@contextlib.contextmanager
def _answered() -> Iterator[None]:
    """A domain error leaves the front as its problem (same status, slug and detail)."""
    try:
        yield
    except ControlError as err:
        raise to_problem(err) from err


class ControlCenter:
    """Runs missions on a :class:`~api.fleet.interface.Fleet` (see the module docstring).

    :param settings: the service settings.
    :param engine: the database engine.
    :param fleet: the vehicles.
    """

    def __init__(self, *, settings: Settings, engine: Engine, fleet: Fleet) -> None:
        self.settings = settings
        self.engine = engine
        self.fleet = fleet
        self.hub = Hub()
        self.emulator: Any = None  # set by the lifespan when the built-in emulator runs
        self.tasks = TaskSet()
        self.loops = TaskSet()
        self.store = MissionStore(engine=engine, hub=self.hub)
        self.planners = PlannerPool(settings)
        self.flights = Flights(
            settings=settings,
            fleet=fleet,
            store=self.store,
            planners=self.planners,
            hub=self.hub,
            spawn=self.tasks.spawn,
        )
        self.launcher = Launcher(
            settings=settings,
            fleet=fleet,
            store=self.store,
            planners=self.planners,
            flights=self.flights,
            hub=self.hub,
        )
        self.decisions = Decisions(
            settings=settings, fleet=fleet, store=self.store, flights=self.flights, hub=self.hub
        )
        self.operator = OperatorActions(fleet=fleet, store=self.store, flights=self.flights)
        self.reconciler = Reconciler(
            settings=settings, fleet=fleet, store=self.store, flights=self.flights
        )
        self.frames = VehicleFrames(
            settings=settings, fleet=fleet, flights=self.flights, hub=self.hub
        )
        self._preview_lock = self.launcher.preview_lock  # read by tests/api/routes/test_preview.py

    # -- what the routes and the lifespan read
    @property
    def runs(self) -> dict[str, MissionRun]:
        """mission id -> the live state of each running mission."""
        return self.flights.runs

    @property
    def default_planner(self) -> str:
        return self.planners.default_planner

    @property
    def planner_note(self) -> str:
        """Why the configured planner is not the one in use ("" when it is)."""
        return self.planners.note

    @property
    def counters(self) -> dict[str, int]:
        """The service's totals: ``replans``, ``uploads``, ``events``."""
        return self.store.counters

    @property
    def last_replan_latency_s(self) -> float | None:
        return self.flights.last_replan_latency_s

    def active_run(self) -> MissionRun | None:
        return self.flights.active_run()

    def vehicle_public(self, v: VehicleView) -> dict[str, Any]:
        return self.frames.public(v)

    def event(self, kind: str, reason: str = "", **kw: Any) -> None:
        """Log a decision or an observation (see :meth:`MissionStore.event`)."""
        self.store.event(kind, reason, **kw)

    # -- lifecycle
    def load_planner(self) -> str:
        """Load the default planner (see :meth:`PlannerPool.load_default`)."""
        return self.planners.load_default()

    async def start(self) -> None:
        self.store.bind(asyncio.get_running_loop())
        await self.fleet.start()
        self.loops.spawn(self.decisions.event_loop(), name="control-events")
        self.loops.spawn(self.decisions.tick_loop(), name="control-tick")
        self.loops.spawn(self.frames.loop(), name="control-ws")
        self.tasks.spawn(self.resume(), name="control-resume")

    async def close(self) -> None:
        await self.loops.cancel_all()
        await self.tasks.cancel_all()
        for run in list(self.runs.values()):
            self.store.save(run)
        await self.store.close()  # drains the writes
        await self.fleet.close()

    # -- the routes' calls
    async def create_mission(
        self, body: MissionCreate, *, idempotency_key: str | None
    ) -> tuple[Mission, bool]:
        """Plan and store a mission (see :meth:`Launcher.create_mission`)."""
        with _answered():
            return await self.launcher.create_mission(body, idempotency_key=idempotency_key)

    async def start_mission(self, mission_id: str, *, run: MissionRun | None = None) -> None:
        """Upload and fly a planned mission (see :meth:`Launcher.start_mission`)."""
        with _answered():
            await self.launcher.start_mission(mission_id, run=run)

    async def preview(self, body: MissionCreate) -> Preview:
        """Plan without storing or flying (see :meth:`Launcher.preview`)."""
        with _answered():
            return await self.launcher.preview(body)

    async def command_vehicle(self, sysid: int, action: str) -> dict[str, Any]:
        """An operator's command to one vehicle (see :meth:`OperatorActions.command_vehicle`)."""
        with _answered():
            return await self.operator.command_vehicle(sysid, action)

    async def recharge_vehicle(self, sysid: int) -> dict[str, Any]:
        """The operator swaps an emulated vehicle's battery on the ground (a real vehicle's is
        swapped by its crew; the service reads its level from BATTERY_STATUS)."""
        import asyncio

        from api.errors import BatterySwapError, UnknownVehicleError
        from sim.emulator.types import EmulatorError

        if self.emulator is None:
            raise BatterySwapError(
                f"vehicle {sysid}: only the built-in emulator's batteries are swapped through the "
                "service; swap a real vehicle's pack by hand (its level is read from its telemetry)",
                sysid=sysid,
            )
        if sysid not in await asyncio.to_thread(lambda: self.emulator.sysids):
            raise UnknownVehicleError(f"no emulated vehicle {sysid}", sysid=sysid)
        try:
            before = await asyncio.to_thread(self.emulator.recharge, sysid)
        except EmulatorError as err:
            raise BatterySwapError(str(err), sysid=sysid) from None
        self.store.event(
            "recharged",
            f"vehicle {sysid}: battery swapped by the operator ({100 * before:.0f} % -> 100 %)",
            sysid=sysid,
        )
        return {"sysid": sysid, "battery_before": round(before, 4), "battery_now": 1.0}

    async def abort(self, mission_id: str, *, reason: str = "aborted by the operator") -> Mission:
        """Bring every vehicle home and end the mission (see :meth:`OperatorActions.abort`)."""
        mission, _ = await self.abort_reporting(mission_id, reason=reason)
        return mission

    async def abort_reporting(
        self, mission_id: str, *, reason: str = "aborted by the operator"
    ) -> tuple[Mission, list[dict[str, Any]]]:
        """:meth:`abort`, with each vehicle's acknowledged outcome (``sysid``, ``outcome``,
        ``confirmed``, ``detail``) for the abort's answer."""
        with _answered():
            return await self.operator.abort(mission_id, reason=reason)

    async def replan(self, run: MissionRun, reason: str, *, t_event: float | None = None) -> None:
        """Plan again from the observed state (see :meth:`Flights.replan`)."""
        await self.flights.replan(run, reason, t_event=t_event)

    async def resume(self) -> None:
        """Reconcile the missions a stopped service left active (see :mod:`api.mission.reconciler`)."""
        await self.reconciler.resume()
