"""FastAPI dependencies as ``Annotated`` aliases: ``SessionDep``, ``SettingsDep``,
``ControlDep``, ``ApiKeyDep`` (the API key on every mutating route) and ``ReadKeyDep`` (the key
on every read of missions, plans and vehicles, unless ``SWARMPLAN_PUBLIC_READS``); and, for the
cached reads, :func:`read_cache_of` and :func:`read_session` (a session opened only on a miss).

:class:`api.limits.GuardMiddleware` checks the same keys before a request body is read; these
dependencies say which routes need one (the middleware reads them off the routes) and put the
bearer scheme into the OpenAPI document.
"""

from __future__ import annotations

import base64
import binascii
import hmac
from collections.abc import AsyncIterator, Iterable
from typing import Annotated

from fastapi import Depends, Request, WebSocket, WebSocketException, status
from fastapi.security import HTTPBearer
from sqlmodel import Session

from api.config import Settings
from api.mission.control import ControlCenter
from api.problems import Problem
from api.store.read_cache import ReadCache

__all__ = [
    "SessionDep",
    "SettingsDep",
    "ControlDep",
    "ApiKeyDep",
    "ReadKeyDep",
    "read_cache_of",
    "read_session",
    "WS_KEY_PROTOCOL",
    "get_session",
    "require_api_key",
    "require_read_key",
    "require_ws_read_key",
    "key_is_valid",
    "bearer_of",
    "ws_key_of",
    "key_problem",
]

#: a browser cannot set ``Authorization`` on a WebSocket: it offers the subprotocol
#: ``swarmplan.key.<base64url of the key>`` instead (and ``swarmplan``, which the server picks)
WS_KEY_PROTOCOL = "swarmplan.key."

_CHALLENGE = 'Bearer realm="swarmplan"'


def key_is_valid(given: str | None, keys: Iterable[str]) -> bool:
    """``given`` is one of ``keys`` (constant-time per key); an empty or absent key never is."""
    if not given:
        return False
    raw = given.encode()
    return any(hmac.compare_digest(raw, k.encode()) for k in keys)


def bearer_of(authorization: str | None) -> str | None:
    """The key of an ``Authorization: Bearer KEY`` header value, ``None`` for any other."""
    if not authorization:
        return None
    scheme, _, cred = authorization.partition(" ")
    if scheme.lower() != "bearer" or not cred.strip():
        return None
    return cred.strip()


def ws_key_of(protocols: Iterable[str]) -> str | None:
    """The key a browser offered as the ``swarmplan.key.<base64url>`` subprotocol, if any."""
    for p in protocols:
        p = p.strip()
        if p.startswith(WS_KEY_PROTOCOL):
            enc = p[len(WS_KEY_PROTOCOL) :]
            try:
                return base64.urlsafe_b64decode(enc + "=" * (-len(enc) % 4)).decode()
            except (binascii.Error, ValueError):
                return None
    return None


def key_problem(given: str | None) -> Problem:
    """The 401 for a missing (``given`` None) or wrong key, with its ``WWW-Authenticate``."""
    if given is None:
        return Problem(
            401,
            "this route needs 'Authorization: Bearer KEY' with a key from SWARMPLAN_API_KEYS",
            slug="unauthorized",
            headers={"WWW-Authenticate": _CHALLENGE},
        )
    return Problem(
        401,
        "the API key is not valid",
        slug="unauthorized",
        headers={"WWW-Authenticate": f'{_CHALLENGE}, error="invalid_token"'},
    )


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


def read_cache_of(request: Request) -> ReadCache:
    """The engine's read cache of public views (:mod:`api.store.read_cache`)."""
    return request.app.state.read_cache


def read_session(request: Request) -> Session:
    """A session for a read the cache missed (``with read_session(request) as session``): what
    :func:`get_session` gives, opened only when the database is needed."""
    return Session(request.app.state.engine)


class _BearerKey(HTTPBearer):
    """The bearer scheme of the OpenAPI document that also checks the key: one dependency per
    route (FastAPI's cost is per dependency) instead of the scheme and a checker on top.

    :param read: a read's key (``None``, no key needed, with ``SWARMPLAN_PUBLIC_READS``)."""

    def __init__(self, *, read: bool) -> None:
        super().__init__(
            auto_error=False,
            scheme_name="HTTPBearer",
            description="an API key from SWARMPLAN_API_KEYS",
        )
        self.read = read

    async def __call__(self, request: Request) -> str | None:  # type: ignore[override]
        settings = request.app.state.settings
        if self.read and settings.public_reads:
            return None
        given = bearer_of(request.headers.get("authorization"))
        if not key_is_valid(given, settings.api_keys):
            raise key_problem(given)
        return given


#: the caller's key on a mutating route, or 401 with ``WWW-Authenticate: Bearer``
require_api_key = _BearerKey(read=False)
#: the caller's key on a read, or 401; ``None`` (no key needed) with
#: ``SWARMPLAN_PUBLIC_READS=true``
require_read_key = _BearerKey(read=True)


async def require_ws_read_key(websocket: WebSocket) -> str | None:
    """``require_read_key`` for the WebSocket: the key from ``Authorization`` or from the
    ``swarmplan.key.<base64url>`` subprotocol; a refusal closes it with 1008 (policy)."""
    settings: Settings = websocket.app.state.settings
    if settings.public_reads:
        return None
    given = bearer_of(websocket.headers.get("authorization")) or ws_key_of(
        websocket.scope.get("subprotocols") or ()
    )
    if not key_is_valid(given, settings.api_keys):
        raise WebSocketException(code=status.WS_1008_POLICY_VIOLATION, reason="API key needed")
    return given


SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
ControlDep = Annotated[ControlCenter, Depends(get_control)]
ApiKeyDep = Annotated[str, Depends(require_api_key)]
ReadKeyDep = Annotated[str | None, Depends(require_read_key)]
