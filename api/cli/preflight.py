"""Checks of ``swarmplan serve``'s settings before anything starts or is printed.

A bad flag or ``SWARMPLAN_*`` variable, a database URL SQLAlchemy cannot use, an unknown planner,
an HTTP port or a ground-station port already in use: each is one line naming the flag (or the
variable, when the value came from the environment or ``.env``) and the fix, and the service is
not started -- no URL, no API key, no uvicorn traceback.

The checks bind the ports once and close them again, so a port taken in the moment between the
check and uvicorn's own bind is still reported by uvicorn; that race is the only case left.
"""

from __future__ import annotations

import argparse
import errno
import math
import socket
from typing import TYPE_CHECKING, Any

from sim.errors import SwarmplanError

if TYPE_CHECKING:
    from pydantic import ValidationError

    from api.config import Settings

__all__ = ["SettingsError", "SERVE_FLAGS", "serve_overrides", "check_serve", "validation_problems"]

#: ``Settings`` field -> the ``swarmplan serve`` flag that sets it
SERVE_FLAGS = {
    "host": "--host",
    "port": "--port",
    "emulate": "--emulate",
    "emulator_speedup": "--speedup",
    "planner": "--planner",
    "database_url": "--database-url",
    "mavlink_url": "--mavlink-url",
    "firmware": "--firmware",
    "kinematics": "--kinematics",
    "vehicles": "--vehicles",
    "mavlink_signing": "--mavlink-signing",
    "emulator_recharge_on_land": "--recharge-on-land",
}
_ARG_OF_FIELD = {"emulator_speedup": "speedup", "emulator_recharge_on_land": "recharge_on_land"}

_DB_FIX = "give sqlite:///PATH or postgresql+psycopg://USER:PW@HOST/DB"


class SettingsError(SwarmplanError, ValueError):
    """Bad service settings: :attr:`problems` holds one line per bad field (the CLI prints one
    ``swarmplan: error:`` line each)."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__("; ".join(self.problems))


def serve_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The ``Settings`` fields that ``serve``'s flags set (flags left out are not in it)."""
    out = {}
    for field in SERVE_FLAGS:
        v = getattr(args, _ARG_OF_FIELD.get(field, field), None)
        if v is not None:
            out[field] = v
    return out


def _source(field: str, overrides: dict[str, Any]) -> str:
    return SERVE_FLAGS[field] if field in overrides else f"SWARMPLAN_{field.upper()}"


def _interval(field: str) -> str | None:
    """The allowed range of a numeric ``Settings`` field from its constraints, e.g. ``0..65535``
    or ``(0, 1000]``; ``None`` for a field without bounds."""
    from api.config import Settings

    info = Settings.model_fields.get(field)
    if info is None:
        return None
    lo = hi = None
    lo_open = hi_open = False
    for m in info.metadata:
        for name in ("ge", "gt", "le", "lt"):
            v = getattr(m, name, None)
            if v is None:
                continue
            if name in ("ge", "gt"):
                lo, lo_open = v, name == "gt"
            else:
                hi, hi_open = v, name == "lt"
    if lo is None and hi is None:
        return None
    if info.annotation is int and not lo_open and not hi_open and lo is not None and hi is not None:
        return f"{lo}..{hi}"
    left = "(" if lo_open or lo is None else "["
    right = ")" if hi_open or hi is None else "]"
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"


#: ``Settings`` fields whose values are secrets: a problem with one never shows the value
_SECRET_FIELDS = {"api_keys"}


def redacted(field: str, value: Any) -> Any:
    """``value`` as a problem line may show it: never an API key, never a database password."""
    if field in _SECRET_FIELDS:
        return "<hidden>"
    if field == "database_url" and isinstance(value, str):
        from sqlalchemy.engine import make_url

        try:
            return make_url(value).render_as_string(hide_password=True)
        except Exception:  # not a URL at all: it holds no password we could find
            return value if "@" not in value else "<hidden>"
    return value


def validation_problems(err: ValidationError, overrides: dict[str, Any]) -> list[str]:
    """One line per bad field of a ``Settings`` validation error, naming the flag or variable."""
    from api.config import Settings

    out = []
    for e in err.errors():
        field = str(e["loc"][0]) if e.get("loc") else ""
        name = _source(field, overrides) if field in SERVE_FLAGS else f"SWARMPLAN_{field.upper()}"
        value = redacted(field, e.get("input"))
        msg = str(e.get("msg", "invalid value"))
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        info = Settings.model_fields.get(field)
        what = f"; {info.description}" if info is not None and info.description else ""
        span = _interval(field)
        if (
            e.get("type") in ("greater_than", "greater_than_equal", "less_than", "less_than_equal")
            and span
        ):
            shown = f"{value:g}" if isinstance(value, float) else value
            out.append(f"{name}: {shown} is outside {span}{what}")
        elif msg.startswith(name):
            out.append(msg)
        else:
            out.append(f"{name}: {value!r}: {msg[:1].lower() + msg[1:]}{what}")
    return out


def _settings(args: argparse.Namespace) -> tuple[Settings, dict[str, Any]]:
    from pydantic import ValidationError

    from api.config import Settings

    overrides = serve_overrides(args)
    speed = overrides.get("emulator_speedup")
    if speed is not None and not math.isfinite(speed):
        raise SettingsError(
            [f"--speedup: {speed} is not a number; give a value in {_interval('emulator_speedup')}"]
        )
    try:
        return Settings(**overrides), overrides
    except ValidationError as err:
        raise SettingsError(validation_problems(err, overrides)) from None


def _check_planners(settings: Settings, overrides: dict[str, Any]) -> list[str]:
    from planner.base import planner_names

    names = planner_names()
    out = []
    if settings.planner not in names:
        out.append(
            f"{_source('planner', overrides)}: planner {settings.planner!r} is unknown; choose one of "
            f"{', '.join(names)}"
        )
    if settings.fallback_planner not in names:
        out.append(
            f"SWARMPLAN_FALLBACK_PLANNER: planner {settings.fallback_planner!r} is unknown; choose one "
            f"of {', '.join(names)}"
        )
    return out


def _check_database(settings: Settings, overrides: dict[str, Any]) -> list[str]:
    """Build the engine the service would build (SQLite: the file is opened; others: the driver
    is imported, no connection is made)."""
    from sqlalchemy.engine import make_url

    name = _source("database_url", overrides)
    url = settings.database_url
    try:
        shown = make_url(url).render_as_string(hide_password=True)
    except Exception:
        return [f"{name}: {url!r} is not a database URL; {_DB_FIX}"]
    try:
        from api.store.db import DatabaseInUse, acquire_service_lock, make_engine

        engine = make_engine(url)
        try:
            # another service on this database: refused here, before a URL or a key is printed
            # (the lock is given back at once; the service takes it again at startup)
            acquire_service_lock(engine)
        except DatabaseInUse as busy:
            return [
                f"{name}: {busy.url} is in use by another swarmplan service ({busy.owner}); "
                "stop that service, or give this one its own database"
            ]
        finally:
            engine.dispose()  # releases the lock
    except Exception as err:
        from sqlalchemy.exc import NoSuchModuleError

        if isinstance(err, NoSuchModuleError):
            reason = f"SQLAlchemy knows no database {make_url(url).drivername!r}"
        elif isinstance(err, ImportError):
            reason = f"its driver is not installed ({err})"
        elif isinstance(err, OSError):
            reason = (err.strerror or str(err)).lower()
        else:
            lines = str(getattr(err, "orig", None) or err).strip().splitlines()
            reason = lines[0] if lines else type(err).__name__
        return [f"{name}: cannot use {shown}: {reason}; {_DB_FIX}"]
    return []


def _bind_problem(host: str, port: int, kind: int, *, what: str, reuse: bool) -> str | None:
    """Why ``host:port`` cannot be bound now, or ``None`` when it can."""
    try:
        infos = socket.getaddrinfo(host, port, type=kind, flags=socket.AI_PASSIVE)
    except socket.gaierror as err:
        return f"{host!r} is not an address of this machine ({err.strerror})"
    family, stype, proto, _, addr = infos[0]
    with socket.socket(family, stype, proto) as s:
        if reuse:  # uvicorn binds with SO_REUSEADDR: a port in TIME_WAIT is free for it too
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as err:
            if err.errno == errno.EADDRINUSE:
                return f"{what} {host}:{port} is in use (another swarmplan serve?)"
            if err.errno == errno.EACCES:
                return f"{what} {port} needs privileges (ports below 1024)"
            if err.errno == errno.EADDRNOTAVAIL:
                return f"{host!r} is not an address of this machine"
            return f"cannot bind {what} {host}:{port}: {(err.strerror or str(err)).lower()}"
    return None


def _check_ports(settings: Settings, overrides: dict[str, Any]) -> list[str]:
    out = []
    if settings.port != 0:
        why = _bind_problem(
            settings.host, settings.port, socket.SOCK_STREAM, what="TCP port", reuse=True
        )
        if why is not None:
            name = _source("host", overrides) if "address" in why else _source("port", overrides)
            fix = (
                "give 127.0.0.1, 0.0.0.0 or the address of one of its interfaces"
                if "address" in why
                else "stop the other process or give another port (0: any free port)"
            )
            out.append(f"{name}: {why}; {fix}")
    from mavlink_bridge.errors import ConnectionUrlError
    from mavlink_bridge.transport import LinkKind, parse_url

    name = _source("mavlink_url", overrides)
    try:
        ep = parse_url(settings.mavlink_url)
    except ConnectionUrlError as err:
        return [*out, f"{name}: {str(err).removeprefix('--connect: ')}"]
    if ep.kind in (LinkKind.UDP_IN, LinkKind.TCP_IN) and ep.port:
        udp = ep.kind is LinkKind.UDP_IN
        why = _bind_problem(
            ep.host,
            ep.port,
            socket.SOCK_DGRAM if udp else socket.SOCK_STREAM,
            what="UDP port" if udp else "TCP port",
            reuse=not udp,
        )
        if why is not None:
            out.append(
                f"{name}: {why}; stop the other ground station or give another port, e.g. "
                f"{ep.kind.value}://{ep.host}:14551"
            )
    return out


def check_serve(args: argparse.Namespace) -> Settings:
    """Every check of ``swarmplan serve``'s settings; raises :class:`SettingsError` with one line
    per problem, or returns the settings."""
    settings, overrides = _settings(args)
    problems = _check_planners(settings, overrides) + _check_ports(settings, overrides)
    if not problems:  # the database last: for SQLite it creates the file
        problems = _check_database(settings, overrides)
    if problems:
        raise SettingsError(problems)
    return settings
