"""After a restart: the missions that were uploading or flying, set against the vehicles.

:meth:`Reconciler.resume` takes every mission the database says was active, waits (bounded) for
its vehicles, downloads each vehicle's mission, compares it with the stored plan, and carries
on; vehicles that do not come back are treated as left.
"""

from __future__ import annotations

import asyncio
import logging
import time

from api import crud
from api.config import Settings
from api.fleet import Fleet
from api.flights import UPLOAD_TIMEOUT_S, Flights, run_from_row
from api.mission_store import MissionStore
from api.models import MissionState
from api.run import MissionRun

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
        """Set ``run`` (stored as ``was``) against its vehicles, then replan if they differ."""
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
            self.store.event(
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
            self.flights.check_done(run)
            return
        self.store.save(
            run, state=MissionState.FLYING.value, reason="flying (resumed after a restart)"
        )
        if need_replan:
            await self.flights.replan(
                run, "resumed after a restart: vehicles' missions differ from the plan"
            )
        self.flights.check_done(run)
