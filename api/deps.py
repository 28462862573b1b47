"""FastAPI dependencies as ``Annotated`` aliases: ``SessionDep``, ``SettingsDep``,
``ControlDep``, and ``ApiKeyDep`` (the API key on every mutating route)."""

from __future__ import annotations

import hmac
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlmodel import Session

from api.config import Settings
from api.control import ControlCenter
from api.problems import Problem

__all__ = ["SessionDep", "SettingsDep", "ControlDep", "ApiKeyDep", "get_session", "require_api_key"]

_bearer = HTTPBearer(auto_error=False, description="an API key from SWARMPLAN_API_KEYS")


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_session(request: Request) -> AsyncIterator[Session]:
    """A session per request. The routes that read run on the event loop: SQLite reads in WAL
    mode take well under a millisecond and never wait on the writer, and one thread (instead of
    a threadpool fighting the loop for the GIL) doubles the throughput under load."""
    with Session(request.app.state.engine) as session:
        yield session


async def get_control(request: Request) -> ControlCenter:
    return request.app.state.control


async def require_api_key(
    request: Request, creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> str:
    """The caller's key, or 401 with ``WWW-Authenticate: Bearer``."""
    challenge = {"WWW-Authenticate": 'Bearer realm="swarmplan"'}
    if creds is None or creds.scheme.lower() != "bearer" or not creds.credentials:
        raise Problem(
            401,
            "this route needs 'Authorization: Bearer KEY' with a key from SWARMPLAN_API_KEYS",
            slug="unauthorized",
            headers=challenge,
        )
    given = creds.credentials.encode()
    keys: list[str] = request.app.state.settings.api_keys
    if not any(hmac.compare_digest(given, k.encode()) for k in keys):
        raise Problem(
            401,
            "the API key is not valid",
            slug="unauthorized",
            headers={"WWW-Authenticate": 'Bearer realm="swarmplan", error="invalid_token"'},
        )
    return creds.credentials


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
ControlDep = Annotated[ControlCenter, Depends(get_control)]
ApiKeyDep = Annotated[str, Depends(require_api_key)]
