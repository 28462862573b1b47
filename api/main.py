"""The FastAPI application: assembles settings, database, fleet, control center and routers.

``create_app(settings)`` is all there is; the lifespan starts the ground-station link, the
optional built-in emulator and the control loop, and on shutdown cancels every task and closes
them in reverse order.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.staticfiles import StaticFiles

from api.config import Settings
from api.errors import install_domain_error_handlers
from api.fleet.interface import Fleet
from api.limits import GuardMiddleware, document_guard
from api.mission.control import ControlCenter
from api.problems import install_problem_handlers
from api.routes import dashboard, health, metrics, missions, preview, vehicles, ws
from api.store.db import init_db, make_engine
from api.store.read_cache import cache_of
from sim.errors import SwarmplanError

__all__ = ["create_app", "quiet_startup_errors"]

log = logging.getLogger(__name__)

DESCRIPTION = """Plans data-collection missions for UAV swarms with the meta-RL policy (or a
baseline), flies them over MAVLink, watches telemetry and replans when UAVs join or leave.

Every change needs `Authorization: Bearer KEY` with a key from `SWARMPLAN_API_KEYS`, and so does
every read of missions, plans, vehicles and `/ws` unless `SWARMPLAN_PUBLIC_READS=true`
(`/health` without a key says only whether the service is up). Bodies are capped at
`SWARMPLAN_MAX_BODY_BYTES` (413) and plans at `SWARMPLAN_MAX_PLAN_SIZE` cells x slots x UAVs
(422). Errors are RFC 9457 `application/problem+json`."""


#: the last startup error a user can fix, for :class:`_StartupErrorFilter`
_startup_error: list[str] = []


class _StartupErrorFilter(logging.Filter):
    """uvicorn logs a failed startup as a traceback; when the lifespan failed with an error the
    user can fix (a port in use, a bad setting: any :class:`~sim.errors.SwarmplanError`), that
    record becomes one line naming the error instead."""

    def filter(self, record: logging.LogRecord) -> bool:
        text = record.getMessage() if not record.exc_info else "Traceback"
        if _startup_error and text.lstrip().startswith("Traceback"):
            record.msg, record.args, record.exc_info, record.exc_text = (
                f"startup failed: {_startup_error[-1]}",
                (),
                None,
                None,
            )
        return True


def quiet_startup_errors() -> None:
    """Install :class:`_StartupErrorFilter` on uvicorn's error logger (CLI entry points)."""
    logger = logging.getLogger("uvicorn.error")
    if not any(isinstance(f, _StartupErrorFilter) for f in logger.filters):
        logger.addFilter(_StartupErrorFilter())


def create_app(
    settings: Settings | None = None,
    *,
    fleet_factory: Callable[[Settings], Fleet] | None = None,
) -> FastAPI:
    """The service. ``fleet_factory`` replaces the MAVLink bridge (tests of the REST layer)."""
    settings = settings or Settings()
    generated = None
    if not settings.api_keys:
        generated = secrets.token_urlsafe(24)
        settings.api_keys = [generated]

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine = make_engine(settings.database_url)
        try:
            init_db(engine)  # takes the one-service-per-database lock
        except SwarmplanError as err:
            _startup_error.append(str(err))
            engine.dispose()
            raise
        if fleet_factory is not None:
            fleet = fleet_factory(settings)
        else:
            from api.fleet.bridge import BridgeFleet

            fleet = BridgeFleet(settings)
        control = ControlCenter(settings=settings, engine=engine, fleet=fleet)
        try:
            await asyncio.to_thread(control.load_planner)
        except SwarmplanError as err:
            _startup_error.append(str(err))
            engine.dispose()  # frees the database's service lock at once
            raise
        app.state.engine = engine
        app.state.read_cache = cache_of(engine, max_bytes=settings.read_cache_bytes)
        app.state.control = control
        emulator: Any = None
        try:
            try:
                await control.start()
            except SwarmplanError as err:
                _startup_error.append(str(err))
                raise
            if settings.emulate > 0:
                from api.fleet.bridge import start_emulator

                try:
                    emulator = await start_emulator(settings, gcs_port=fleet.port)  # type: ignore[attr-defined]
                except SwarmplanError as err:
                    _startup_error.append(str(err))
                    raise
                control.emulator = emulator
            if generated:  # the key itself is printed once by `swarmplan serve`, never logged
                log.warning("no SWARMPLAN_API_KEYS set: this run accepts one generated key")
            yield
        finally:
            await control.close()
            if emulator is not None:
                await asyncio.to_thread(emulator.stop)
            engine.dispose()

    app = FastAPI(
        title="swarmplan control center",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # /docs is served from the vendored swagger-ui (dashboard.docs_router)
        redoc_url=None,
    )
    app.state.settings = settings
    app.state.generated_api_key = generated
    install_problem_handlers(app)
    install_domain_error_handlers(app)
    routers = [
        health.router,
        metrics.router,  # GET /metrics: the link counters (Prometheus)
        preview.router,  # POST /missions/preview, before /missions/{id}
        missions.router,
        vehicles.router,
        ws.router,
        dashboard.router,
        dashboard.config_router,
    ]
    if settings.docs:
        routers.append(dashboard.docs_router)
    for router in routers:
        app.include_router(router)
    app.mount("/static", StaticFiles(directory=dashboard.STATIC_DIR), name="static")
    # the key before the body, the body cap and the security headers, in front of every route
    guarded = [r for router in routers for r in router.routes]
    app.add_middleware(GuardMiddleware, settings=settings, routes=guarded)
    document_guard(app, guarded)
    if settings.cors_origins:  # off unless configured
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type", "Idempotency-Key"],
            expose_headers=["Location", "Idempotent-Replayed", "Retry-After"],
        )
    return app
