"""The database engine: SQLite by default (a file path), PostgreSQL by URL
(``postgresql+psycopg://USER:PW@HOST/DB``, psycopg 3).

One service per database: :func:`init_db` takes the database's service lock before it touches
the schema, and a second service on the same database refuses to start with one line naming
the owner (:class:`DatabaseInUse`). Two control loops on one database would each resume the
other's flying missions and write their progress over each other's. The lock is a PostgreSQL
advisory lock held by one connection, or on SQLite an exclusive ``flock`` on ``DB.service-lock``
beside the file; either is released when the engine is disposed or the process dies (a
``kill -9`` included), so a restart never finds a stale lock.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import socket
import weakref
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pydantic_core
from sqlalchemy import event, inspect, text
from sqlalchemy.engine import Connection, Engine, make_url
from sqlalchemy.pool import NullPool, QueuePool
from sqlmodel import Session, SQLModel, create_engine

from api.store import models  # noqa: F401  (registers the tables)
from api.store.models import ServiceLock
from sim.errors import SwarmplanError

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Windows
    fcntl = None  # type: ignore[assignment]  # no file locks there: SQLite runs unlocked

__all__ = [
    "DatabaseInUse",
    "ServiceLockHandle",
    "make_engine",
    "init_db",
    "acquire_service_lock",
    "release_service_lock",
    "LOCK_NAME",
]

log = logging.getLogger(__name__)

#: the name of the service's lock (the row of :class:`api.store.models.ServiceLock`)
LOCK_NAME = "swarmplan-service"
#: seconds a PostgreSQL connection attempt may take
CONNECT_TIMEOUT_S = 10


class DatabaseInUse(SwarmplanError):
    """Another swarmplan service holds this database's service lock.

    :param url: the database (password hidden); :param owner: who holds it, as far as known.
    """

    def __init__(self, url: str, owner: str) -> None:
        self.url = url
        self.owner = owner
        super().__init__(
            f"SWARMPLAN_DATABASE_URL: {url} is in use by another swarmplan service ({owner}); "
            "stop that service, or give this one its own database"
        )


def _json_dumps(value: Any) -> str:
    """The JSON columns' encoder: pydantic-core's (Rust), several times ``json.dumps``' speed on
    the plans and progress every mission writes; the same text for what the service stores
    (dicts, lists, str, int, float, bool, None; ``NaN`` as ``json.dumps`` writes it)."""
    return pydantic_core.to_json(value).decode()


#: what every engine of the service is made with (the JSON columns' codec)
_ENGINE_KW: dict[str, Any] = {
    "json_serializer": _json_dumps,
    "json_deserializer": pydantic_core.from_json,
}


def make_engine(url: str) -> Engine:
    """An engine for ``url``; for SQLite the parent folder is created and WAL mode switched on;
    PostgreSQL sessions run in UTC with a bounded connect time. JSON columns go through
    pydantic-core (:func:`_json_dumps`)."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        # the event loop never touches the pool (api.mission.control writes from one thread), so request
        # threads and the writer share a pool large enough for the threadpool
        engine = create_engine(
            url,
            connect_args={"check_same_thread": False, "timeout": 10},
            poolclass=QueuePool,
            pool_size=8,
            max_overflow=40,
            pool_timeout=10,
            **_ENGINE_KW,
        )

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn, _record) -> None:  # pragma: no cover - driver hook
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.execute("PRAGMA busy_timeout=10000")
            cur.close()

        if u.database and u.database != ":memory:":
            with engine.connect() as conn:  # WAL is a property of the file: set it once
                conn.exec_driver_sql("PRAGMA journal_mode=WAL")
        return engine
    return create_engine(
        url,
        pool_pre_ping=True,
        pool_size=20,
        max_overflow=40,
        pool_timeout=10,
        connect_args=_pg_connect_args(url),
        **_ENGINE_KW,
    )


def _pg_connect_args(url: str) -> dict[str, Any]:
    """Timestamps are stored without a zone: every session reads and writes them in UTC, whatever
    the server's ``timezone``."""
    if make_url(url).get_backend_name() != "postgresql":
        return {}
    return {"connect_timeout": CONNECT_TIMEOUT_S, "options": "-c timezone=UTC"}


def _shown(engine: Engine) -> str:
    return engine.url.render_as_string(hide_password=True)


class ServiceLockHandle:
    """A held service lock; :meth:`release` gives it up (idempotent)."""

    def __init__(self, *, release: Any, where: str) -> None:
        self._release = release
        self.where = where

    @property
    def held(self) -> bool:
        return self._release is not None

    def release(self) -> None:
        fn, self._release = self._release, None
        if fn is not None:
            fn()
            log.debug("service lock released (%s)", self.where)


def _owner_text(pid: Any, host: Any, since: Any) -> str:
    if isinstance(since, datetime):
        since = (since if since.tzinfo else since.replace(tzinfo=UTC)).isoformat(timespec="seconds")
    when = since
    return f"pid {pid} on {host}, since {when}"


def _pg_lock_key(conn: Connection) -> int:
    """A 64-bit advisory-lock key of this schema (advisory locks are per database already)."""
    schema = conn.execute(text("SELECT current_schema()")).scalar_one()
    digest = hashlib.sha256(f"{LOCK_NAME}:{schema}".encode()).digest()
    return int.from_bytes(digest[:8], "big", signed=True)


def _acquire_pg(engine: Engine) -> ServiceLockHandle:
    # its own connection, outside the engine's pool (disposing the pool must not drop it first)
    lock_engine = create_engine(
        engine.url, poolclass=NullPool, connect_args=_pg_connect_args(str(engine.url))
    )
    conn = lock_engine.connect().execution_options(isolation_level="AUTOCOMMIT")
    try:
        key = _pg_lock_key(conn)
        got = conn.execute(text("SELECT pg_try_advisory_lock(:k)"), {"k": key}).scalar_one()
        if not got:
            owner = "owner unknown"
            try:
                row = conn.execute(
                    text("SELECT pid, host, started_at FROM servicelock WHERE name = :n"),
                    {"n": LOCK_NAME},
                ).first()
                if row is not None:
                    owner = _owner_text(*row)
            except Exception:  # noqa: BLE001 - the table may not exist yet; the error stands
                pass
            raise DatabaseInUse(_shown(engine), owner)
    except BaseException:
        conn.close()
        lock_engine.dispose()
        raise

    def release() -> None:
        try:
            conn.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": key})
        except Exception as err:  # noqa: BLE001 - closing the connection releases it anyway
            log.debug("advisory unlock: %s", err)
        finally:
            conn.close()
            lock_engine.dispose()

    return ServiceLockHandle(release=release, where=f"advisory lock {key}")


def _acquire_sqlite(engine: Engine) -> ServiceLockHandle | None:
    database = engine.url.database
    if not database or database == ":memory:" or fcntl is None:
        return None
    path = Path(database).expanduser()
    lock_path = path.with_name(path.name + ".service-lock")
    fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        try:
            raw = os.pread(fd, 4096, 0).decode(errors="replace")
            info = json.loads(raw) if raw.strip() else {}
            owner = _owner_text(info.get("pid"), info.get("host"), info.get("started_at"))
        except ValueError:
            owner = "owner unknown"
        os.close(fd)
        raise DatabaseInUse(_shown(engine), f"{owner}; lock file {lock_path}") from None
    me = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started_at": datetime.now(UTC).isoformat(timespec="seconds"),
    }
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(me).encode(), 0)

    def release() -> None:
        try:
            fcntl.flock(fd, fcntl.LOCK_UN)
        finally:
            os.close(fd)

    return ServiceLockHandle(release=release, where=str(lock_path))


def _record_owner(engine: Engine) -> None:
    with Session(engine) as session:
        row = session.get(ServiceLock, LOCK_NAME) or ServiceLock(name=LOCK_NAME, pid=0, host="")
        row.pid = os.getpid()
        row.host = socket.gethostname()[:255]
        row.started_at = datetime.now(UTC)
        session.add(row)
        session.commit()


#: the lock each engine holds (released by :func:`release_service_lock`, ``engine.dispose()``,
#: or when the engine is garbage-collected)
_locks: weakref.WeakKeyDictionary[Engine, ServiceLockHandle] = weakref.WeakKeyDictionary()


def acquire_service_lock(engine: Engine) -> ServiceLockHandle | None:
    """Take the database's service lock for this engine, or raise :class:`DatabaseInUse`.
    Released by :func:`release_service_lock` or ``engine.dispose()``. None: nothing to lock
    (an in-memory SQLite database)."""
    held = _locks.get(engine)
    if held is not None and held.held:
        return held
    backend = engine.url.get_backend_name()
    handle = _acquire_pg(engine) if backend == "postgresql" else None
    if backend == "sqlite":
        handle = _acquire_sqlite(engine)
    if handle is None:
        return None
    _locks[engine] = handle
    if not event.contains(engine, "engine_disposed", release_service_lock):
        event.listen(engine, "engine_disposed", release_service_lock)
    weakref.finalize(engine, handle.release)
    return handle


def release_service_lock(engine: Engine) -> None:
    """Give up the engine's service lock, if it holds one (idempotent)."""
    handle = _locks.pop(engine, None)
    if handle is not None:
        handle.release()


def init_db(engine: Engine) -> None:
    """Take the service lock (:class:`DatabaseInUse` when another service holds the database),
    then create the tables and any index they lack (a database made by an older version gets
    the new indexes too)."""
    acquire_service_lock(engine)
    try:
        existing = set(inspect(engine).get_table_names())
        SQLModel.metadata.create_all(engine)  # new tables come with their indexes
        with engine.begin() as conn:
            found = inspect(conn)
            for table in SQLModel.metadata.sorted_tables:
                if table.name not in existing:
                    continue
                have = {ix["name"] for ix in found.get_indexes(table.name)}
                for index in table.indexes:
                    if index.name not in have:
                        log.info("adding index %s to %s", index.name, table.name)
                        index.create(conn)
        _record_owner(engine)
    except BaseException:
        release_service_lock(engine)
        raise
    log.info("database ready at %s", _shown(engine))
