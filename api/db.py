"""The database engine: SQLite by default (a file path), PostgreSQL by URL."""

from __future__ import annotations

import logging
from pathlib import Path

from sqlalchemy import event
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.pool import QueuePool
from sqlmodel import SQLModel, create_engine

from api import models  # noqa: F401  (registers the tables)

__all__ = ["make_engine", "init_db"]

log = logging.getLogger(__name__)


def make_engine(url: str) -> Engine:
    """An engine for ``url``; for SQLite the parent folder is created and WAL mode switched on."""
    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).expanduser().parent.mkdir(parents=True, exist_ok=True)
        # the event loop never touches the pool (api.control writes from one thread), so request
        # threads and the writer share a pool large enough for the threadpool
        engine = create_engine(
            url,
            connect_args={"check_same_thread": False, "timeout": 10},
            poolclass=QueuePool,
            pool_size=8,
            max_overflow=40,
            pool_timeout=10,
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
    return create_engine(url, pool_pre_ping=True, pool_size=20, max_overflow=40)


def init_db(engine: Engine) -> None:
    SQLModel.metadata.create_all(engine)
    log.info("database ready at %s", engine.url.render_as_string(hide_password=True))
