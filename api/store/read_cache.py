"""A read-through cache of the public views the REST reads serve (``GET /missions``, ``GET
/missions/{id}``), as the JSON bytes of the answer, never stale.

**Why it can know.** One service owns a database (:mod:`api.store.db`'s service lock), so every write
to it is made by this process, and every write here goes through a SQLAlchemy ``Session``
(:mod:`api.store.crud`, on :class:`api.store.mission_store.MissionStore`'s writer thread). Session events
(:func:`install`) see each flush: which missions it touched (a :class:`~api.store.models.Mission`
row, or an event or plan of one); once the transaction commits, the engine's cache hears of it
(:meth:`ReadCache.changed`). An ORM bulk ``UPDATE``/``DELETE``/``INSERT`` statement, whose rows
are unknown, counts as a change of everything. A write made with Core outside a ``Session`` is
not seen unless the writer names what it changed (:func:`note_changed`, as
:func:`api.store.crud.save_new_mission` does for its Core inserts).

**How a view stays fresh.** Each cache belongs to one engine (:func:`cache_of`; two services on
two databases share nothing). It keeps a change clock: every committed change moves it and
marks the clock on what changed (``mission:ID`` for that mission's row, events and plans;
``missions`` for any mission row, which every list depends on). A reader takes a
:meth:`~ReadCache.token` (the clock) *before* it reads the database and stores its view with
that token; a view is served only while nothing it depends on changed after its token. So a
view read before a commit and stored after it is never served, and a write is seen by the
first read after its commit, through the API as through the database.

**Memory bound.** At most ``max_entries`` views and ``max_bytes`` bytes of them, least recently
used first out (a single view larger than a quarter of ``max_bytes`` is not kept); and at most
``max_tracked`` change marks: older marks fold into one floor (a view older than the floor is a
miss, never a stale hit). The defaults, ``SWARMPLAN_READ_CACHE_BYTES`` = 16 MiB and 1,024
views, hold the detail of every mission a busy dashboard reads; ``0`` bytes turns it off.
"""

from __future__ import annotations

import threading
import weakref
from collections import OrderedDict
from collections.abc import Hashable, Iterable
from typing import Any

from sqlalchemy import event
from sqlalchemy.engine import Engine
from sqlalchemy.orm import ORMExecuteState, Session

from api.store.models import EventRecord, Mission, PlanRecord

__all__ = [
    "ReadCache",
    "cache_of",
    "install",
    "MISSIONS",
    "mission_dep",
    "note_changed",
    "DEFAULT_MAX_BYTES",
    "DEFAULT_MAX_ENTRIES",
]

#: the dependency of every mission list: any mission row
MISSIONS = "missions"
DEFAULT_MAX_BYTES = 16 * 1024 * 1024
DEFAULT_MAX_ENTRIES = 1024
DEFAULT_MAX_TRACKED = 8192
#: ``session.info`` keys of the changes a session flushed and has not committed yet
_PENDING = "swarmplan_read_cache_changed"
_EVERYTHING = "swarmplan_read_cache_everything"


def mission_dep(mission_id: str) -> str:
    """The dependency of one mission's detail: its row, its events and its plans."""
    return f"mission:{mission_id}"


class ReadCache:
    """Views by key, each valid while its dependencies are unchanged since its token (see the
    module docstring). Thread-safe: the writer thread reports changes, the event loop reads.

    :param max_bytes: bytes of views kept at most (0: nothing is kept).
    :param max_entries: views kept at most.
    :param max_tracked: change marks kept at most (older ones fold into the floor).
    """

    def __init__(
        self,
        *,
        max_bytes: int = DEFAULT_MAX_BYTES,
        max_entries: int = DEFAULT_MAX_ENTRIES,
        max_tracked: int = DEFAULT_MAX_TRACKED,
    ) -> None:
        self.max_bytes = max(0, int(max_bytes))
        self.max_entries = max(0, int(max_entries))
        self.max_tracked = max(1, int(max_tracked))
        self._lock = threading.Lock()
        self._clock = 0
        #: dependency -> clock of its last change, least recently changed first
        self._changed: OrderedDict[str, int] = OrderedDict()
        #: the last change of any dependency no longer in ``_changed``
        self._floor = 0
        #: key -> (token, dependencies, body), least recently used first
        self._views: OrderedDict[Hashable, tuple[int, tuple[str, ...], bytes]] = OrderedDict()
        self._bytes = 0
        self.hits = 0
        self.misses = 0

    # -- the writers' side
    def changed(self, deps: Iterable[str]) -> None:
        """``deps`` changed (a transaction that wrote them committed)."""
        deps = list(deps)
        if not deps:
            return
        with self._lock:
            self._clock += 1
            for d in deps:
                self._changed[d] = self._clock
                self._changed.move_to_end(d)
            while len(self._changed) > self.max_tracked:
                _, at = self._changed.popitem(last=False)
                self._floor = max(self._floor, at)

    def changed_everything(self) -> None:
        """Anything may have changed: no view older than now is served."""
        with self._lock:
            self._clock += 1
            self._floor = self._clock
            self._changed.clear()
            self._views.clear()
            self._bytes = 0

    # -- the readers' side
    def token(self) -> int:
        """The clock now: take it before reading the database, store the view with it."""
        with self._lock:
            return self._clock

    def _fresh(self, token: int, deps: tuple[str, ...]) -> bool:
        return all(self._changed.get(d, self._floor) <= token for d in deps)

    def get(self, key: Hashable) -> bytes | None:
        """The view stored under ``key``, if nothing it depends on changed since it was read."""
        with self._lock:
            entry = self._views.get(key)
            if entry is not None:
                token, deps, body = entry
                if self._fresh(token, deps):
                    self._views.move_to_end(key)
                    self.hits += 1
                    return body
                del self._views[key]
                self._bytes -= len(body)
            self.misses += 1
            return None

    def put(self, key: Hashable, deps: Iterable[str], token: int, body: bytes) -> None:
        """Keep ``body``, read after ``token`` was taken, as the view ``key`` of ``deps``
        (unless one of them changed since ``token``: then it may be stale, and is dropped)."""
        deps = tuple(deps)
        size = len(body)
        if size > self.max_bytes // 4 or self.max_entries == 0:
            return
        with self._lock:
            if not self._fresh(token, deps):
                return
            old = self._views.pop(key, None)
            if old is not None:
                self._bytes -= len(old[2])
            self._views[key] = (token, deps, body)
            self._bytes += size
            while self._views and (
                self._bytes > self.max_bytes or len(self._views) > self.max_entries
            ):
                _, (_, _, dropped) = self._views.popitem(last=False)
                self._bytes -= len(dropped)

    def stats(self) -> dict[str, int]:
        """Views and bytes held, hits and misses since the start."""
        with self._lock:
            return {
                "views": len(self._views),
                "bytes": self._bytes,
                "hits": self.hits,
                "misses": self.misses,
                "tracked": len(self._changed),
            }


_caches: weakref.WeakKeyDictionary[Engine, ReadCache] = weakref.WeakKeyDictionary()
_caches_lock = threading.Lock()


def cache_of(engine: Engine, **limits: Any) -> ReadCache:
    """The read cache of ``engine`` (made on first use with ``limits``: see :class:`ReadCache`);
    installs the session events that keep it fresh."""
    install()
    with _caches_lock:
        cache = _caches.get(engine)
        if cache is None:
            cache = _caches[engine] = ReadCache(**limits)
        return cache


def _deps_of(obj: Any) -> list[str]:
    if isinstance(obj, Mission):
        return [MISSIONS, mission_dep(obj.id)]
    if isinstance(obj, EventRecord | PlanRecord) and obj.mission_id:
        return [mission_dep(obj.mission_id)]
    return []


def note_changed(session: Session, deps: Iterable[str]) -> None:
    """``session``'s transaction wrote ``deps`` outside the unit of work (a Core statement on
    its connection): the caches hear of it when it commits, as of a flush."""
    session.info.setdefault(_PENDING, set()).update(deps)


def _after_flush(session: Session, _context: Any) -> None:
    pending: set[str] = session.info.setdefault(_PENDING, set())
    for obj in (*session.new, *session.dirty, *session.deleted):
        pending.update(_deps_of(obj))


def _do_orm_execute(state: ORMExecuteState) -> None:
    if state.is_update or state.is_delete or state.is_insert:
        state.session.info[_EVERYTHING] = True


def _cache_of_session(session: Session) -> ReadCache | None:
    bind = session.bind
    engine = bind if isinstance(bind, Engine) else getattr(bind, "engine", None)
    if engine is None:
        return None
    with _caches_lock:
        return _caches.get(engine)


def _after_commit(session: Session) -> None:
    pending = session.info.pop(_PENDING, None)
    everything = session.info.pop(_EVERYTHING, False)
    if not pending and not everything:
        return
    cache = _cache_of_session(session)
    if cache is None:
        return
    if everything:
        cache.changed_everything()
    else:
        cache.changed(pending or ())


def _after_rollback(session: Session) -> None:
    session.info.pop(_PENDING, None)
    session.info.pop(_EVERYTHING, None)


_installed = False
_install_lock = threading.Lock()


def install() -> None:
    """Listen to every ``Session``'s flushes, commits and rollbacks (once per process)."""
    global _installed
    with _install_lock:
        if _installed:
            return
        event.listen(Session, "after_flush", _after_flush)
        event.listen(Session, "do_orm_execute", _do_orm_execute)
        event.listen(Session, "after_commit", _after_commit)
        event.listen(Session, "after_rollback", _after_rollback)
        _installed = True
