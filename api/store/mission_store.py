"""The missions' database side of the closed loop: one writer thread, the event log, progress.

The event loop never waits on the database: every write goes, in order, to one writer thread
(:meth:`MissionStore.later`), and the reads the loop needs are awaited on that same thread
(:meth:`MissionStore.db`), so they see every write queued before them. An event is published on
the WebSocket hub once it is stored (it then has its id and time).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

from sqlalchemy.engine import Engine
from sqlmodel import Session

from api.hub import Hub
from api.store import crud

if TYPE_CHECKING:
    from api.mission.run import MissionRun

__all__ = ["MissionStore"]

log = logging.getLogger(__name__)


class MissionStore:
    """Ordered writes, loop-safe reads and the event log (see the module docstring).

    :param engine: the database engine.
    :param hub: where stored events are published.
    """

    def __init__(self, *, engine: Engine, hub: Hub) -> None:
        self.engine = engine
        self.hub = hub
        #: the service's totals since it started (``replans``, ``uploads``, ``events``)
        self.counters = {"replans": 0, "uploads": 0, "events": 0}
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="swarmplan-db")
        self._loop: asyncio.AbstractEventLoop | None = None

    def bind(self, loop: asyncio.AbstractEventLoop) -> None:
        """The event loop that stored events are published on."""
        self._loop = loop

    async def db(self, fn: Callable[..., Any], /, **kwargs: Any) -> Any:
        """``fn(session=..., **kwargs)`` on the writer thread, after every queued write."""

        def call() -> Any:
            with Session(self.engine, expire_on_commit=False) as s:
                return fn(session=s, **kwargs)

        return await asyncio.get_running_loop().run_in_executor(self._writer, call)

    def later(self, fn: Callable[..., Any], /, **kwargs: Any) -> None:
        """Queue ``fn(session=..., **kwargs)`` on the writer thread (a failure is logged)."""

        def call() -> None:
            try:
                with Session(self.engine, expire_on_commit=False) as s:
                    fn(session=s, **kwargs)
            except Exception:
                log.exception("database write %s failed", getattr(fn, "__name__", fn))

        self._writer.submit(call)

    async def close(self) -> None:
        """Wait for every queued write, then stop the writer thread."""
        await asyncio.get_running_loop().run_in_executor(self._writer, lambda: None)
        self._writer.shutdown(wait=True)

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
        hub = self.hub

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
                    loop.call_soon_threadsafe(hub.publish, msg)

        self.later(write)

    def save(self, run: MissionRun, **fields: Any) -> None:
        """Store the run's progress (and ``fields`` of the mission row: state, reason ...)."""
        self.later(
            crud.update_mission, mission_id=run.mission_id, progress=run.to_progress(), **fields
        )

    def bump(self, run: MissionRun, *, replans: int = 0, uploads: int = 0) -> None:
        """Add to the mission's replan and upload counts (and store its progress)."""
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

        self.later(write)
        self.counters["replans"] += replans
        self.counters["uploads"] += uploads
