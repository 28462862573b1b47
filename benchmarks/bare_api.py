"""The yardstick of ``bench api``'s ``rest_vs_bare``: a bare FastAPI app with routes of the same
shape as the service's (same paths, methods, bearer check and response bodies), answering from
memory -- no database, no planner, no link, no middleware. What the service achieves as a
fraction of this is what its own work costs, on the same machine in the same run.

The bodies are the service's own answers, captured by the benchmark just before, passed in a
JSON file named by ``SWARMPLAN_BARE_BODIES`` (``{"GET /health": {...}, ...}``); run with
``python -m uvicorn benchmarks.bare_api:app --port PORT``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, FastAPI, Header, HTTPException, Request
from fastapi.responses import JSONResponse

__all__ = ["make_app", "app"]


def make_app(bodies: dict[str, Any], key: str) -> FastAPI:
    """The bare app answering ``bodies`` (route key ``"METHOD /path"`` -> JSON) to ``key``."""
    bare = FastAPI(title="bare", docs_url=None, redoc_url=None, openapi_url=None)

    def need_key(authorization: Annotated[str | None, Header()] = None) -> None:
        if authorization != f"Bearer {key}":
            raise HTTPException(401, "key")

    auth = [Depends(need_key)]

    @bare.get("/health", dependencies=auth)
    async def health() -> JSONResponse:
        return JSONResponse(bodies.get("GET /health", {}))

    @bare.get("/vehicles", dependencies=auth)
    async def vehicles() -> JSONResponse:
        return JSONResponse(bodies.get("GET /vehicles", {}))

    @bare.get("/missions", dependencies=auth)
    async def missions(limit: int = 50) -> JSONResponse:
        return JSONResponse(bodies.get("GET /missions", {}))

    @bare.get("/missions/{mission_id}", dependencies=auth)
    async def mission(mission_id: str) -> JSONResponse:
        return JSONResponse(bodies.get("GET /missions/{id}", {}))

    @bare.post("/missions", status_code=201, dependencies=auth)
    async def create(request: Request) -> JSONResponse:
        await request.json()
        return JSONResponse(bodies.get("POST /missions", {}), status_code=201)

    return bare


def _from_env() -> FastAPI:
    path = os.environ.get("SWARMPLAN_BARE_BODIES")
    bodies = json.loads(Path(path).read_text()) if path else {}
    return make_app(bodies, os.environ.get("SWARMPLAN_BARE_KEY", ""))


app = _from_env()
