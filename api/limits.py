"""Bounded work and the door of the service: the planning size cap, and
:class:`GuardMiddleware`, a pure ASGI middleware that runs before any route.

For every HTTP request the middleware, in this order:

1. checks the API key of a route that needs one (the routes say so through
   :func:`api.deps.require_api_key` / :func:`api.deps.require_read_key`) -- a 401 is answered
   without reading a byte of the body;
2. caps the body at ``settings.max_body_bytes``: a ``Content-Length`` over it is a 413 at once,
   and a body without one (chunked) is counted as it streams and cut off with a 413 the moment it
   passes the cap, so at most the cap is ever held in memory;
3. adds the security headers (:func:`security_headers`) to every answer, errors included.

A WebSocket handshake to a route that needs a key is refused (HTTP 403) before it is accepted.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Awaitable, Callable, MutableMapping, Sequence
from typing import Any
from urllib.parse import urlsplit

from starlette.routing import Match

from api.config import Settings
from api.deps import (
    bearer_of,
    key_is_valid,
    key_problem,
    require_api_key,
    require_read_key,
    require_ws_read_key,
    ws_key_of,
)
from api.problems import Problem, problem_response
from sim.errors import ScenarioError

__all__ = [
    "GuardMiddleware",
    "plan_size",
    "check_plan_size",
    "planned_uavs",
    "is_planning_error",
    "planning_problem",
    "security_headers",
    "content_security_policy",
    "document_guard",
]

log = logging.getLogger(__name__)

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


# ----------------------------------------------------------------------------- planning size
def plan_size(*, cells: int, slots: int, uavs: int) -> int:
    """The size of a planning problem: cells x slots x UAVs (what the planners' memory and time
    grow with; the paper's frame is 25 x 24 x 4 = 2,400)."""
    return int(cells) * int(slots) * int(uavs)


def planned_uavs(body: Any, *, on_link: int) -> int:
    """How many UAVs a ``MissionCreate`` body plans for: its ``vehicles``, else ``n_vehicles``,
    else every vehicle on the link (``on_link``), else the 4 a plan-only mission assumes."""
    if body.vehicles is not None:
        return len(body.vehicles)
    if body.n_vehicles is not None:
        return int(body.n_vehicles)
    return on_link if on_link > 0 else 4


def check_plan_size(body: Any, *, uavs: int, settings: Settings) -> None:
    """A 422 problem (naming ``grid``) when the body's cells x slots x UAVs is over
    ``settings.max_plan_size``; called before any planning."""
    cells = int(body.grid.rows) * int(body.grid.cols)
    size = plan_size(cells=cells, slots=body.slots, uavs=uavs)
    cap = settings.max_plan_size
    if size <= cap:
        return
    msg = (
        f"the mission is too large to plan: {body.grid.rows}x{body.grid.cols} cells x "
        f"{body.slots} slots x {uavs} UAVs = {size:,} > {cap:,}; use a smaller grid, fewer "
        "slots or fewer vehicles (or raise SWARMPLAN_MAX_PLAN_SIZE)"
    )
    raise Problem(
        422,
        f"grid: {msg}",
        slug="mission-too-large",
        errors=[{"field": "grid", "message": msg, "type": "too_large"}],
        plan_size=size,
        max_plan_size=cap,
    )


def is_planning_error(err: Exception) -> bool:
    """``err`` says the planner cannot plan this scenario: the model refused it
    (:class:`~sim.errors.ScenarioError`), a learned policy does not fit it (``PolicyError``:
    trained on another grid) or the scenario is past pomo's size bound (``PlanSizeError``: the
    500s schemathesis found). Checked without importing the planners (torch) when none ran."""
    if isinstance(err, ScenarioError):
        return True
    learned = sys.modules.get("planner.baselines.learned")
    if learned is not None and isinstance(err, learned.PolicyError):
        return True
    pomo = sys.modules.get("planner.pomo.planner")  # a grid or swarm past pomo's size bound
    return pomo is not None and isinstance(err, pomo.PlanSizeError)


def planning_problem(err: Exception, *, planner: str | None) -> Problem:
    """A planner that cannot plan this scenario as a 422 naming ``planner``, never a 500."""
    msg = f"planner {planner or 'default'!r} cannot plan this mission: {err}"
    return Problem(
        422,
        f"planner: {msg}",
        slug="validation-error",
        errors=[{"field": "planner", "message": msg, "type": "planner_refused"}],
    )


# ----------------------------------------------------------------------------- headers
def content_security_policy(settings: Settings) -> str:
    """Scripts, styles, frames and fetches from the service only; images also from ``data:``
    (Leaflet's and swagger-ui's icons) and from the tile server's origin when one is set."""
    img = ["'self'", "data:", "blob:"]
    if settings.tiles_url and settings.tiles_url.startswith(("http://", "https://")):
        parts = urlsplit(settings.tiles_url.replace("{s}", "a"))
        host = parts.netloc
        if "{s}" in settings.tiles_url:  # subdomain template {s}.tile.example
            host = "*." + host.split(".", 1)[1] if "." in host else host
        img.append(f"{parts.scheme}://{host}")
    return "; ".join(
        [
            "default-src 'self'",
            "script-src 'self'",
            "style-src 'self'",
            f"img-src {' '.join(img)}",
            "connect-src 'self'",
            "font-src 'self'",
            "object-src 'none'",
            "base-uri 'none'",
            "form-action 'self'",
            "frame-ancestors 'none'",
        ]
    )


def security_headers(settings: Settings) -> list[tuple[bytes, bytes]]:
    """The headers on every answer: CSP, ``X-Frame-Options: DENY``, ``nosniff``, no referrer."""
    return [
        (b"content-security-policy", content_security_policy(settings).encode()),
        (b"x-frame-options", b"DENY"),
        (b"x-content-type-options", b"nosniff"),
        (b"referrer-policy", b"no-referrer"),
        (b"cross-origin-opener-policy", b"same-origin"),
    ]


# ----------------------------------------------------------------------------- the middleware
_WRITE, _READ = "write", "read"
_BODY_METHODS = {"POST", "PUT", "PATCH", "DELETE"}


def _calls(dependant: Any) -> set[Any]:
    out: set[Any] = set()
    stack = [dependant]
    while stack:
        d = stack.pop()
        if getattr(d, "call", None) is not None:
            out.add(d.call)
        stack.extend(getattr(d, "dependencies", []) or [])
    return out


def _access_of(route: Any) -> str | None:
    """``write`` (a key always), ``read`` (a key unless public reads) or ``None``, from the
    route's dependencies."""
    dependant = getattr(route, "dependant", None)
    if dependant is None:
        return None
    calls = _calls(dependant)
    if require_api_key in calls:
        return _WRITE
    if require_read_key in calls or require_ws_read_key in calls:
        return _READ
    return None


def document_guard(app: Any, routes: Sequence[Any]) -> None:
    """Make ``app.openapi()`` say what :class:`GuardMiddleware` answers: a 401 on every route
    that needs a key and a 413 on every route with a body, whatever the route itself lists."""
    from api.problems import problem_doc

    build = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return dict(app.openapi_schema)
        schema: dict[str, Any] = build()
        for route in routes:
            access = _access_of(route)
            ops = schema.get("paths", {}).get(getattr(route, "path", ""), {})
            for method in getattr(route, "methods", None) or ():
                op = ops.get(method.lower())
                if op is None:
                    continue
                responses = op.setdefault("responses", {})
                if access is not None:
                    responses.setdefault("401", problem_doc(401))
                if method in _BODY_METHODS:
                    responses.setdefault("413", problem_doc(413))
        app.openapi_schema = schema
        return schema

    app.openapi = openapi


class _TooLarge(Exception):
    pass


#: request paths whose route access :class:`GuardMiddleware` remembers
_ACCESS_SEEN_MAX = 4096


class GuardMiddleware:
    """Key before body, body cap, security headers (see the module docstring).

    :param app: the ASGI application it wraps (the FastAPI app's inner stack).
    :param settings: the service settings (keys, ``public_reads``, ``max_body_bytes``).
    :param routes: the service's routes, in the order they were included (each router's
        ``routes``): a request's route, and so whether it needs a key, is found among them as
        the app's router finds it (the first full match).
    """

    def __init__(self, app: ASGIApp, *, settings: Settings, routes: Sequence[Any]) -> None:
        self.app = app
        self.settings = settings
        self._headers = security_headers(settings)
        self._routes = [(r, _access_of(r)) for r in routes]
        #: (method, root_path, path) -> the answer of :meth:`_route_access` (bounded: ids vary)
        self._access_seen: dict[tuple[str, str, str], tuple[str | None, set[str] | None]] = {}

    def _route_access(self, scope: Scope) -> tuple[str | None, set[str] | None]:
        key = (scope.get("method", ""), scope.get("root_path", ""), scope.get("path", ""))
        hit = self._access_seen.get(key)
        if hit is None:
            hit = self._match_access(scope)
            if len(self._access_seen) >= _ACCESS_SEEN_MAX:
                self._access_seen.clear()
            self._access_seen[key] = hit
        return hit

    def _match_access(self, scope: Scope) -> tuple[str | None, set[str] | None]:
        """The access of the route this request goes to, and, when only the method is wrong,
        every method its path has (for the 405's ``Allow``). As in OpenAPI, a concrete path
        shadows a templated one: ``OPTIONS /missions/preview`` allows POST (the preview), not
        also GET (``/missions/{mission_id}`` with the id "preview")."""
        allowed: dict[int, set[str]] = {}
        for route, access in self._routes:
            match, _ = route.matches(scope)
            if match is Match.FULL:
                return access, None
            if match is Match.PARTIAL:
                n_params = len(getattr(route, "param_convertors", None) or ())
                allowed.setdefault(n_params, set()).update(getattr(route, "methods", None) or ())
        return None, allowed[min(allowed)] if allowed else None

    def _needs_key(self, access: str | None) -> bool:
        return access == _WRITE or (access == _READ and not self.settings.public_reads)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "websocket":
            await self._websocket(scope, receive, send)
            return
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                have = {k.lower() for k, _ in headers}
                headers.extend((k, v) for k, v in self._headers if k not in have)
                message["headers"] = headers
            await send(message)

        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        access, allowed = self._route_access(scope)
        if allowed is not None:  # the path is ours, the method is not: 405 naming them all
            methods = ", ".join(sorted(allowed))
            p = Problem(
                405,
                f"{scope['method']} is not a method of {scope['path']}; use {methods}",
                slug="method-not-allowed",
                headers={"Allow": methods},
            )
            await self._problem(scope, receive, send_with_headers, p)
            return
        if self._needs_key(access):
            given = bearer_of(headers.get("authorization"))
            if not key_is_valid(given, self.settings.api_keys):
                await self._problem(scope, receive, send_with_headers, key_problem(given))
                return
        cap = self.settings.max_body_bytes
        if scope["method"] not in _BODY_METHODS and "content-length" not in headers:
            await self.app(scope, receive, send_with_headers)
            return
        declared = headers.get("content-length")
        if declared is not None:
            if not declared.strip().isdigit():
                await self._problem(
                    scope,
                    receive,
                    send_with_headers,
                    Problem(400, "Content-Length: not a number of bytes", slug="bad-request"),
                )
                return
            if int(declared) > cap:
                await self._problem(scope, receive, send_with_headers, self._too_large(cap))
                return
        try:
            body = await self._read_capped(receive, cap)
        except _TooLarge:
            await self._problem(scope, receive, send_with_headers, self._too_large(cap))
            return
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send_with_headers)

    @staticmethod
    async def _read_capped(receive: Receive, cap: int) -> bytes:
        chunks: list[bytes] = []
        total = 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                break
            chunk = message.get("body", b"") or b""
            total += len(chunk)
            if total > cap:
                raise _TooLarge
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        return b"".join(chunks)

    @staticmethod
    def _too_large(cap: int) -> Problem:
        return Problem(
            413,
            f"the request body is over {cap:,} bytes (SWARMPLAN_MAX_BODY_BYTES); send a smaller one",
            slug="body-too-large",
            headers={"Connection": "close"},
        )

    @staticmethod
    async def _problem(scope: Scope, receive: Receive, send: Send, p: Problem) -> None:
        response = problem_response(
            status=p.status_code,
            detail=str(p.detail),
            slug=p.slug,
            headers=dict(p.headers) if p.headers else None,
            instance=scope.get("path"),
        )
        await response(scope, receive, send)

    async def _websocket(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self._needs_key(self._route_access(scope)[0]):
            headers = {
                k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]
            }
            given = bearer_of(headers.get("authorization")) or ws_key_of(
                scope.get("subprotocols") or ()
            )
            if not key_is_valid(given, self.settings.api_keys):
                await receive()  # websocket.connect
                await send({"type": "websocket.close", "code": 1008, "reason": "API key needed"})
                return
        await self.app(scope, receive, send)
