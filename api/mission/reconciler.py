"""After a restart: the missions that were uploading or flying, set against the vehicles.

:meth:`Reconciler.resume` takes every mission the database says was active, waits (bounded) for
its vehicles, downloads each vehicle's mission and compares it with the stored plan. Then the
mission carries on from the figures it had stored (issue 12 §5, the truth after faults):

* a vehicle that does not come back has left;
* one in the air flies on; one on the ground flies again while work is left (else it is done);
* every vehicle with work gets its mission again (a replan), so that the new ground station
  knows each mission and sees it end;
* a mission a restart cut into ends ``completed`` only with its demand met; with demand unmet
  once every vehicle is done it ends ``interrupted`` (:meth:`~api.mission.flights.Flights.check_done`).
"""

from __future__ import annotations

import asyncio
import logging
import time

from api.config import Settings
from api.fleet.interface import Fleet
from api.mission.flights import UPLOAD_TIMEOUT_S, Flights, run_from_row
from api.mission.run import MissionRun, UavState, UavTrack
from api.store import crud
from api.store.mission_store import MissionStore
from api.store.models import MissionState

__all__ = ["Reconciler"]

log = logging.getLogger(__name__)


class Reconciler:
    """Restart reconciliation (see the module docstring)."""

    def __init__(
        self, *, settings: Settings, fleet: Fleet, store: MissionStore, flights: Flights
    ) -> None:
        self.settings = settings
        self.fleet = fleet
        self.store = store
        self.flights = flights

    async def resume(self) -> None:
        """Reconcile missions that were uploading or flying when the service stopped."""
        flights = self.flights
        rows = await self.store.db(crud.active_missions)
        for m in rows:
            run = run_from_row(m)
            if flights.runs:
                flights.finish(run, MissionState.FAILED, "another mission resumed first")
                continue
            flights.runs[m.id] = run
            run.started_wall = time.monotonic()
            self.store.event(
                "resumed",
                f"service restarted while the mission was {m.state}; reconciling with the vehicles",
                mission_id=m.id,
            )
            try:
                await self.reconcile(run, m.state)
            except Exception as err:
                log.exception("reconcile of %s failed", m.id)
                flights.finish(run, MissionState.FAILED, f"reconcile failed: {err}")

    async def reconcile(self, run: MissionRun, was: str) -> None:
        """Set ``run`` (stored as ``was``) against its vehicles, then replan and upload to every
        vehicle that has work: the new ground station follows only missions it uploaded (their
        end, their items), and a vehicle found on the ground flies again from where it is."""
        run.restarts += 1
        async with run.lock:  # no decision on the run's vehicles until they are reconciled
            differ = await self._set_against_vehicles(run, was)
        if not run.active():
            self.flights.check_done(run)
            return
        self.store.save(
            run, state=MissionState.FLYING.value, reason="flying (resumed after a restart)"
        )
        why = (
            "vehicles' missions differ from the plan"
            if differ
            else "every vehicle gets its mission again so that the new ground station follows it"
        )
        await self.flights.replan(run, f"resumed after a restart: {why}")
        self.flights.check_done(run)

    async def _wait_for_vehicles(self, want: list[int]) -> None:
        deadline = time.monotonic() + self.settings.reconcile_timeout_s
        while time.monotonic() < deadline:
            views = self.fleet.vehicles()
            if all(s in views and views[s].healthy for s in want):
                return
            await asyncio.sleep(0.1)

    async def _set_against_vehicles(self, run: MissionRun, was: str) -> bool:
        """Each vehicle's state from what it reports: gone (left), in the air (flying), on the
        ground (waiting to fly again while work is left, else finished). Returns whether some
        vehicle's mission differs from the stored plan."""
        want = [t.sysid for t in run.active()]
        await self._wait_for_vehicles(want)
        views = self.fleet.vehicles()
        differ = was != MissionState.FLYING.value
        for sysid in want:
            t = run.uavs[sysid]
            v = views.get(sysid)
            if v is None or not v.healthy:
                t.state = UavState.LEFT
                self.store.event(
                    "left",
                    f"vehicle {sysid} did not come back within {self.settings.reconcile_timeout_s} s",
                    mission_id=run.mission_id,
                    sysid=sysid,
                )
                continue
            try:
                items = await asyncio.wait_for(self.fleet.download(sysid), UPLOAD_TIMEOUT_S)
            except Exception as err:
                self.store.event(
                    "reconciled",
                    f"vehicle {sysid}: download failed ({err}); will re-upload",
                    mission_id=run.mission_id,
                    sysid=sysid,
                )
                differ = True
                items = None
            match = items is not None and self._matches(run, t, items)
            differ = differ or not match
            if v.in_air:
                t.state = UavState.FLYING
                t.airborne_seen = True
                what = "in the air: flies on"
            elif run.work_left():
                # landed (or never took off, or a fresh vehicle): it flies again from where it
                # is, with the figures as observed
                t.state, t.cell, t.last_xy = UavState.WAITING, -1, None
                t.airborne_seen, t.grounded_since_s = False, None
                what = "on the ground: flies again"
            else:
                t.state = UavState.FINISHED
                what = "on the ground: nothing is left to serve"
            if items is not None:
                self.store.event(
                    "reconciled",
                    f"vehicle {sysid}: {len(items)} items on board, "
                    f"{'matches' if match else 'differs from'} plan v{run.plan_version}; {what}",
                    mission_id=run.mission_id,
                    sysid=sysid,
                    items=len(items),
                    matches=match,
                    in_air=v.in_air,
                )
        return differ

    @staticmethod
    def _matches(run: MissionRun, t: UavTrack, items: list[tuple[float, float, float]]) -> bool:
        """Whether the downloaded items fly the cells of the UAV's stored plan."""
        cells = []
        for lat, lon, _alt in items:
            x, y = run.local(lat, lon)
            if 0 <= x <= run.scenario.area.width_m and 0 <= y <= run.scenario.area.height_m:
                cells.append(run.cell_at(x, y))
        planned = [c for k, c in enumerate(t.plan_cells) if k == 0 or c != t.plan_cells[k - 1]]
        return bool(cells) and set(cells) <= set(planned) | {t.cell}
