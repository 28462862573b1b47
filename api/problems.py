"""Errors as RFC 9457 problem details (``application/problem+json``).

Every error the service returns has ``type``, ``title``, ``status`` and ``detail``; a 422 also
lists ``errors`` (``{"field": "area.origin.lat", "message": ...}``) and its ``detail`` names the
first field.
"""

from __future__ import annotations

import logging
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

__all__ = [
    "PROBLEM_JSON",
    "Problem",
    "problem_response",
    "install_problem_handlers",
    "PROBLEM_RESPONSES",
    "problem_doc",
]

log = logging.getLogger(__name__)

PROBLEM_JSON = "application/problem+json"
_BASE = "https://swarmplan.dev/problems/"


class Problem(HTTPException):
    """An HTTP error with a problem type slug (``conflict``, ``not-found`` ...)."""

    def __init__(
        self,
        status: int,
        detail: str,
        *,
        slug: str | None = None,
        headers: dict[str, str] | None = None,
        **extra: Any,
    ) -> None:
        super().__init__(status_code=status, detail=detail, headers=headers)
        self.slug = slug
        self.extra = extra


def problem_response(
    *,
    status: int,
    detail: str,
    slug: str | None = None,
    headers: dict[str, str] | None = None,
    instance: str | None = None,
    **extra: Any,
) -> JSONResponse:
    title = HTTPStatus(status).phrase if status in HTTPStatus._value2member_map_ else "Error"
    body: dict[str, Any] = {
        "type": _BASE + (slug or title.lower().replace(" ", "-")),
        "title": title,
        "status": status,
        "detail": detail,
    }
    if instance:
        body["instance"] = instance
    body.update(extra)
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


def _field(loc: tuple[Any, ...] | list[Any]) -> str:
    parts = [str(p) for p in loc]
    if parts and parts[0] in ("body", "query", "path", "header"):
        parts = parts[1:]
    return ".".join(parts) or "body"


def install_problem_handlers(app: FastAPI) -> None:
    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        slug = getattr(exc, "slug", None)
        extra = getattr(exc, "extra", {}) or {}
        return problem_response(
            status=exc.status_code,
            detail=str(exc.detail),
            slug=slug,
            headers=getattr(exc, "headers", None),
            instance=request.url.path,
            **extra,
        )

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = []
        for e in exc.errors():
            msg = str(e.get("msg", "invalid"))
            if msg.startswith("Value error, "):
                msg = msg[len("Value error, ") :]
            errors.append(
                {"field": _field(e.get("loc", ())), "message": msg, "type": e.get("type", "")}
            )
        first = errors[0] if errors else {"field": "body", "message": "invalid"}
        return problem_response(
            status=422,
            detail=f"{first['field']}: {first['message']}",
            slug="validation-error",
            instance=request.url.path,
            errors=errors,
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(
            status=500,
            detail=f"internal error ({type(exc).__name__}); see the service log",
            instance=request.url.path,
        )


_PROBLEM_SCHEMA = {
    "type": "object",
    "properties": {
        "type": {"type": "string"},
        "title": {"type": "string"},
        "status": {"type": "integer"},
        "detail": {"type": "string"},
        "instance": {"type": "string"},
    },
}


def problem_doc(code: int, description: str | None = None) -> dict[str, Any]:
    """``responses=`` entry of one problem status (its description and the problem body)."""
    return {
        "description": description or HTTPStatus(code).phrase,
        "content": {PROBLEM_JSON: {"schema": _PROBLEM_SCHEMA}},
    }


#: ``responses=`` for routes, so that OpenAPI documents the problem bodies every route may give:
#: 400 (a body that is not JSON), 401 (no or a wrong key), 404, 409, 413 (a body over
#: SWARMPLAN_MAX_BODY_BYTES) and 422 (a field out of bounds, naming it)
PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: problem_doc(code) for code in (400, 401, 404, 409, 413, 422)
}
