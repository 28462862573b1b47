"""From what the vehicles do to what the mission does: the event-to-decision loop and the tick.

A vehicle joining (new heartbeat), leaving (heartbeat lost, low battery, an RTL or landing we
did not ask for) or finishing is an event (:meth:`Decisions.on_fleet_event`); joins and leaves
replan from the observed state. Every decision is written to the mission's event log with its
reason. The tick (:meth:`Decisions.tick`) turns telemetry into visits, notices a vehicle that
landed at the end of its mission, steps the home keeper and ends a mission that ran too long.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Coroutine
from typing import Any

from api.config import Settings
from api.errors import ControlError
from api.fleet.interface import Fleet, FleetEvent, FleetEventKind, VehicleView
from api.hub import Hub
from api.mission.endings import end_at_time_bound
from api.mission.flights import Flights
from api.mission.run import MissionRun, UavState, UavTrack
from api.store.mission_store import MissionStore

__all__ = ["Decisions", "TICK_S", "GROUNDED_GRACE_S", "MAX_REFLIGHTS"]

log = logging.getLogger(__name__)

#: period of the tick (s)
TICK_S = 0.1
#: a 'flying' UAV on the ground and disarmed this long with its plan unfinished has stalled (s)
GROUNDED_GRACE_S = 5.0
#: times a stalled UAV is flown again before it leaves the swarm
MAX_REFLIGHTS = 2

_VERB = {
    FleetEventKind.JOINED: "is on the link",
    FleetEventKind.REJOINED: "is back on the link",
    FleetEventKind.LEFT: "left the link",
    FleetEventKind.FINISHED: "finished its mission",
}


class Decisions:
    """The event-to-decision loop and the tick (see the module docstring)."""

    def __init__(
        self,
        *,
        settings: Settings,
        fleet: Fleet,
        store: MissionStore,
        flights: Flights,
        hub: Hub,
    ) -> None:
        self.settings = settings
        self.fleet = fleet
        self.store = store
        self.flights = flights
        self.hub = hub

    # -- the loops
    async def event_loop(self) -> None:
        """Decide on every fleet event, in order; a failed decision is logged, never fatal."""
        while True:
            ev = await self.fleet.next_event()
            try:
                await self.on_fleet_event(ev)
            except ControlError as err:
                log.warning("fleet event %s: %s", ev, err)
            except Exception:
                log.exception("fleet event %s failed", ev)

    async def tick_loop(self) -> None:
        while True:
            await asyncio.sleep(TICK_S)
            try:
                self.tick()
            except Exception:
                log.exception("control tick failed")

    # -- events
    async def on_fleet_event(self, ev: FleetEvent) -> None:
        t_event = time.monotonic()
        run = self.flights.active_run()
        if run is None:
            why = f": {ev.reason}" if ev.reason else ""
            self.store.event(
                ev.kind.value,
                f"vehicle {ev.sysid} {_VERB[ev.kind]}{why} (no mission is flying)",
                sysid=ev.sysid,
                **ev.data,
            )
            return
        if ev.kind in (FleetEventKind.JOINED, FleetEventKind.REJOINED):
            await self._joined(run, ev, t_event)
        elif ev.kind is FleetEventKind.LEFT:
            await self._left(run, ev, t_event)
        elif ev.kind is FleetEventKind.FINISHED:
            await self._finished(run, ev, t_event)

    async def _joined(self, run: MissionRun, ev: FleetEvent, t_event: float) -> None:
        mid = run.mission_id
        t = run.uavs.get(ev.sysid)
        if t is not None and t.state in (UavState.FLYING, UavState.WAITING):
            self.store.event(
                ev.kind.value,
                f"vehicle {ev.sysid} is back on the link; it keeps its mission",
                mission_id=mid,
                sysid=ev.sysid,
            )
            return
        if ev.sysid in self.flights.operated.get(mid, {}):
            self.store.event(
                ev.kind.value,
                f"vehicle {ev.sysid} is back on the link; the operator has it "
                "(not part of this mission any more)",
                mission_id=mid,
                sysid=ev.sysid,
            )
            return
        if not run.adopt_joiners and t is None:
            self.store.event(
                ev.kind.value,
                f"vehicle {ev.sysid} joined the link; not part of this mission",
                mission_id=mid,
                sysid=ev.sysid,
            )
            return
        slot = run.free_slot()
        self.flights.homes(run).forget(ev.sysid)
        if t is None:
            run.uavs[ev.sysid] = UavTrack(sysid=ev.sysid, slot=slot)
        else:
            t.state, t.slot, t.cell, t.last_xy = UavState.WAITING, slot, -1, None
        self.store.event(
            ev.kind.value,
            f"vehicle {ev.sysid} joined the swarm (slot {slot}): replan to share the work",
            mission_id=mid,
            sysid=ev.sysid,
            slot=slot,
        )
        await self.flights.replan(run, f"vehicle {ev.sysid} joined", t_event=t_event)

    async def _left(self, run: MissionRun, ev: FleetEvent, t_event: float) -> None:
        mid = run.mission_id
        t = run.uavs.get(ev.sysid)
        if t is None or t.state not in (UavState.FLYING, UavState.WAITING):
            self.store.event("left", ev.reason, mission_id=mid, sysid=ev.sysid)
            return
        t.state = UavState.LEFT
        run.setbacks.append(f"vehicle {ev.sysid} left the swarm ({ev.reason or 'lost'})")
        self.store.save(run)
        self.store.event(
            "left",
            f"vehicle {ev.sysid} left the swarm: {ev.reason or 'lost'}; replan its targets",
            mission_id=mid,
            sysid=ev.sysid,
        )
        homes = self.flights.homes(run)
        if ev.reason == "heartbeat_lost":
            homes.hand_over(
                ev.sysid, "its link is lost (its own GCS-loss failsafe should bring it home)"
            )
        elif ev.reason == "low_battery":
            # RTL commanded, not left to its failsafe
            homes.send_home(ev.sysid, "it left on a low battery")
        else:
            homes.send_home(
                ev.sysid, f"it left the swarm ({ev.reason}) and is flying home on its own"
            )
        if run.active():
            await self.flights.replan(
                run, f"vehicle {ev.sysid} left ({ev.reason or 'lost'})", t_event=t_event
            )
        self.flights.check_done(run)

    async def _finished(self, run: MissionRun, ev: FleetEvent, t_event: float) -> None:
        mid = run.mission_id
        t = run.uavs.get(ev.sysid)
        if t is None or t.state != UavState.FLYING:
            return
        v = self.fleet.vehicles().get(ev.sysid)
        if v is not None:
            run.observe(t, v)  # the last reached items first: the event can beat the tick
        t.state = UavState.FINISHED
        as_planned = t.plan_version == run.plan_version and t.plan_done()
        self.store.save(run)
        self.store.event(
            "finished",
            f"vehicle {ev.sysid} finished its mission"
            + (" as planned" if as_planned else " with cells of its route not seen"),
            mission_id=mid,
            sysid=ev.sysid,
            visits=len(t.track),
        )
        unmet = int(run.remaining.sum())
        uncovered = int((run.in_area & ~run.covered).sum())  # the no-fly cells cannot be
        flying = [u.sysid for u in run.uavs.values() if u.state == UavState.FLYING]
        if as_planned:
            # the plan being flown holds the rest: the others fly on (issue 22 §2)
            self.store.event(
                "no_replan",
                f"vehicle {ev.sysid} flew its route as planned; the others fly on",
                mission_id=mid,
                sysid=ev.sysid,
            )
        elif (unmet or uncovered) and flying and run.finish_replans < 2 * len(run.uavs):
            run.finish_replans += 1
            await self.flights.replan(
                run,
                f"vehicle {ev.sysid} finished with {unmet} demand unmet and {uncovered} "
                "cells unvisited: share what is left",
                t_event=t_event,
            )
        else:
            if not (unmet or uncovered):
                why = "nothing left to serve"
            elif not flying:
                why = "no other vehicle is flying"
            else:
                why = "finish replans exhausted for this mission"
            self.store.event(
                "no_replan",
                f"vehicle {ev.sysid} finished; no replan: {why}",
                mission_id=mid,
                sysid=ev.sysid,
            )
        if t.state == UavState.FINISHED:
            v = self.fleet.vehicles().get(ev.sysid)
            if v is None or v.armed or v.in_air:
                self.flights.homes(run).send_home(ev.sysid, "its work is done")
        self.flights.check_done(run)

    # -- the tick
    def tick(self) -> None:
        """Telemetry to visits; landed-at-the-end detection; the home keeper; the time bound."""
        flights = self.flights
        if not flights.runs:
            return
        views = self.fleet.vehicles()
        now_s = time.monotonic()
        for run in list(flights.runs.values()):
            changed = False
            for t in run.uavs.values():
                v = views.get(t.sysid)
                if v is None:
                    continue
                if run.observe(t, v):
                    changed = True
                verdict = on_the_ground(run, t, v, now_s)
                if verdict is not None:
                    changed = True
                    self._grounded(run, t, verdict)
            if flights.homes(run).step(views, self._spawner(f"home-{run.mission_id}")):
                changed = True
            if changed:
                self.store.save(run)
                self.hub.publish(
                    {
                        "type": "progress",
                        "mission_id": run.mission_id,
                        **run.metrics(),
                        "visits": run.visits.tolist(),
                        "remaining": run.remaining.tolist(),
                    }
                )
                flights.check_done(run)
            if (
                run.mission_id in flights.runs
                and time.monotonic() - run.started_wall > self.settings.mission_timeout_s
            ):
                end_at_time_bound(flights, run, self.settings.mission_timeout_s)

    def _spawner(self, name: str) -> Callable[[Coroutine[Any, Any, Any]], Any]:
        """``spawn(coro)`` for the home keeper: a background task named ``name``."""
        spawn = self.flights.spawn

        def start(coro: Coroutine[Any, Any, Any]) -> Any:
            return spawn(coro, name=name)

        return start

    def _grounded(self, run: MissionRun, t: UavTrack, verdict: str) -> None:
        """Act on :meth:`_on_the_ground`'s verdict: the UAV is done, flies again (bounded by
        :data:`MAX_REFLIGHTS`) or leaves the swarm."""
        mid, sysid = run.mission_id, t.sysid
        t.grounded_since_s = None
        if verdict == "finished":
            t.state = UavState.FINISHED
            self.store.event(
                "finished",
                f"vehicle {sysid} landed at the end of its mission",
                mission_id=mid,
                sysid=sysid,
                visits=len(t.track),
            )
        elif not run.work_left():
            t.state = UavState.FINISHED
            self.store.event(
                "finished",
                f"vehicle {sysid} is on the ground with its plan unfinished; nothing is left "
                "to serve",
                mission_id=mid,
                sysid=sysid,
                visits=len(t.track),
            )
        elif t.reflown < MAX_REFLIGHTS:
            t.reflown += 1
            t.state, t.cell, t.last_xy, t.airborne_seen = UavState.WAITING, -1, None, False
            self.store.event(
                "stalled",
                f"vehicle {sysid} is on the ground, disarmed, with its plan unfinished: "
                f"fly it again ({t.reflown} of {MAX_REFLIGHTS})",
                mission_id=mid,
                sysid=sysid,
            )
            self.flights.spawn_replan(run, f"vehicle {sysid} stayed on the ground: fly it again")
        else:
            t.state = UavState.LEFT
            run.setbacks.append(f"vehicle {sysid} stayed on the ground")
            self.store.event(
                "left",
                f"vehicle {sysid} stays on the ground with its plan unfinished after "
                f"{MAX_REFLIGHTS} tries to fly it again: out of the swarm; replan its targets",
                mission_id=mid,
                sysid=sysid,
            )
            if run.active():
                self.flights.spawn_replan(run, f"vehicle {sysid} left (stays on the ground)")


def on_the_ground(run: MissionRun, t: UavTrack, v: VehicleView, now_s: float) -> str | None:
    """What a 'flying' UAV that is on the ground and disarmed has done: ``finished`` when it
    was seen in the air and no cell of its plan is left; ``stalled`` when it stayed there
    :data:`GROUNDED_GRACE_S` with its plan unfinished (it was landing when a restarted
    service sent it a mission, or it never took off); None while neither holds."""
    if t.state != UavState.FLYING or run.lock.locked() or v.in_air or v.armed:
        t.grounded_since_s = None
        return None
    if t.airborne_seen and t.plan_done():
        return "finished"
    if t.grounded_since_s is None:
        t.grounded_since_s = now_s
    if now_s - t.grounded_since_s >= GROUNDED_GRACE_S:
        return "stalled"
    return None
