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
from fastapi.staticfiles import StaticFiles

from api.config import Settings
from api.control import ControlCenter
from api.db import init_db, make_engine
from api.fleet import Fleet
from api.problems import install_problem_handlers
from api.routes import dashboard, health, missions, vehicles, ws

__all__ = ["create_app"]

log = logging.getLogger(__name__)

DESCRIPTION = """Plans data-collection missions for UAV swarms with the meta-RL policy (or a
baseline), flies them over MAVLink, watches telemetry and replans when UAVs join or leave.

Mutating routes need `Authorization: Bearer KEY` with a key from `SWARMPLAN_API_KEYS`.
Errors are RFC 9457 `application/problem+json`."""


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
        init_db(engine)
        if fleet_factory is not None:
            fleet = fleet_factory(settings)
        else:
            from api.link import BridgeFleet

            fleet = BridgeFleet(settings)
        control = ControlCenter(settings=settings, engine=engine, fleet=fleet)
        await asyncio.to_thread(control.load_planner)
        app.state.engine = engine
        app.state.control = control
        emulator: Any = None
        try:
            await control.start()
            if settings.emulate > 0:
                from api.link import start_emulator

                emulator = await start_emulator(settings, gcs_port=fleet.port)  # type: ignore[attr-defined]
                control.emulator = emulator
            if generated:
                log.warning("no SWARMPLAN_API_KEYS set: this run accepts the generated key %s", generated)
            yield
        finally:
            await control.close()
            if emulator is not None:
                await asyncio.to_thread(emulator.stop)
            engine.dispose()

    app = FastAPI(title="swarmplan control center", version="0.1.0", description=DESCRIPTION, lifespan=lifespan)
    app.state.settings = settings
    app.state.generated_api_key = generated
    install_problem_handlers(app)
    app.include_router(health.router)
    app.include_router(missions.router)
    app.include_router(vehicles.router)
    app.include_router(ws.router)
    app.include_router(dashboard.router)
    app.mount("/static", StaticFiles(directory=dashboard.STATIC_DIR), name="static")
    return app
