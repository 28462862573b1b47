"""A tiny local HTTP control port for a running swarm (``swarmplan emulate --control-port``).

Bound to 127.0.0.1 only; JSON in query strings, JSON out. Examples::

    curl -s localhost:14600/vehicles                       # every vehicle's snapshot
    curl -s localhost:14600/state?sysid=2
    curl -s -X POST localhost:14600/spawn                  # a join: {"sysid": 8, "port": 14547}
    curl -s -X POST localhost:14600/kill?sysid=3
    curl -s -X POST 'localhost:14600/fault?sysid=2&packet_loss_pct=30&duration_s=10'
    curl -s -X POST 'localhost:14600/fault?link_cut_s=5'   # no sysid: every vehicle
    curl -s -X POST 'localhost:14600/fault?sysid=4&battery_fraction=0.1'

Errors come back as ``{"error": "..."}`` with status 400 (bad input) or 404 (no such vehicle).
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import logging
from enum import Enum
from typing import Any, Protocol
from urllib.parse import parse_qs, urlsplit

from sim.emulator.types import (
    EmulatorError,
    Fault,
    LinkDirection,
    UnknownVehicleError,
    VehicleSnapshot,
)

__all__ = ["ControlledSwarm", "serve_control", "snapshot_json"]


class ControlledSwarm(Protocol):
    """What the control port needs of a swarm (:class:`~sim.emulator.swarm.EmulatorSwarm`
    satisfies it); the port never imports the swarm, the swarm starts the port."""

    @property
    def ports(self) -> dict[int, int]: ...

    def states(self) -> dict[int, VehicleSnapshot]: ...

    def vehicle_state(self, sysid: int) -> VehicleSnapshot: ...

    def add_vehicle(self) -> int: ...

    def kill(self, sysid: int) -> None: ...

    def inject(self, sysid: int | None, fault: Fault) -> None: ...


log = logging.getLogger(__name__)
_READ_TIMEOUT_S = 5.0
_MAX_REQUEST_BYTES = 16_384
_FAULT_FIELDS = {
    "packet_loss_pct": float,
    "duplicate_pct": float,
    "reorder_pct": float,
    "corrupt_pct": float,
    "link_cut_s": float,
    "battery_fraction": float,
    "duration_s": float,
}


def _plain(value: Any) -> Any:
    if isinstance(value, Enum):
        return value.name.lower()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, float) and value != value:  # NaN is not JSON
        return None
    return value


def snapshot_json(snapshot: Any) -> dict[str, Any]:
    """A :class:`VehicleSnapshot` (or a :class:`Fault`) as plain JSON-able data, enums as
    lower-case names; a snapshot also gets its ``landed`` and ``alive`` properties."""
    out = _plain(snapshot)
    for prop in ("landed", "alive"):
        if hasattr(snapshot, prop):
            out[prop] = getattr(snapshot, prop)
    return out


def _handle(swarm: ControlledSwarm, method: str, target: str) -> tuple[int, dict[str, Any]]:
    url = urlsplit(target)
    q = {k: v[-1] for k, v in parse_qs(url.query).items()}
    path = url.path.rstrip("/") or "/"
    sysid = int(q["sysid"]) if "sysid" in q else None
    if method == "GET" and path == "/vehicles":
        return 200, {"vehicles": [snapshot_json(s) for s in swarm.states().values()]}
    if method == "GET" and path == "/state":
        if sysid is None:
            raise ValueError("state: give ?sysid=N")
        return 200, snapshot_json(swarm.vehicle_state(sysid))
    if method == "POST" and path == "/spawn":
        new = swarm.add_vehicle()
        return 200, {"sysid": new, "port": swarm.ports[new]}
    if method == "POST" and path == "/kill":
        if sysid is None:
            raise ValueError("kill: give ?sysid=N")
        swarm.kill(sysid)
        return 200, {"killed": sysid}
    if method == "POST" and path == "/fault":
        kwargs: dict[str, Any] = {k: conv(q[k]) for k, conv in _FAULT_FIELDS.items() if k in q}
        if "direction" in q:
            kwargs["direction"] = LinkDirection(q["direction"])
        unknown = set(q) - set(_FAULT_FIELDS) - {"sysid", "direction"}
        if unknown:
            raise ValueError(
                f"fault: unknown fields {sorted(unknown)}; known: {sorted(_FAULT_FIELDS)}"
            )
        fault = Fault(**kwargs)
        swarm.inject(sysid, fault)
        return 200, {"sysid": sysid, "fault": snapshot_json(fault)}
    return 404, {
        "error": f"no route {method} {path}; see GET /vehicles, POST /spawn, /kill, /fault"
    }


async def _client(
    swarm: ControlledSwarm, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
) -> None:
    try:
        head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), _READ_TIMEOUT_S)
        line = head.split(b"\r\n", 1)[0].decode("latin-1")
        parts = line.split()
        if len(parts) < 2:
            status, body = 400, {"error": "bad request line"}
        else:
            try:
                status, body = _handle(swarm, parts[0].upper(), parts[1])
            except UnknownVehicleError as err:
                status, body = 404, {"error": str(err)}
            except (EmulatorError, ValueError, KeyError) as err:
                status, body = 400, {"error": str(err)}
    except (TimeoutError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
        writer.close()
        return
    data = json.dumps(body).encode()
    reason = {200: "OK", 400: "Bad Request", 404: "Not Found"}.get(status, "Error")
    writer.write(
        f"HTTP/1.1 {status} {reason}\r\nContent-Type: application/json\r\n"
        f"Content-Length: {len(data)}\r\nConnection: close\r\n\r\n".encode()
        + data
    )
    try:
        await asyncio.wait_for(writer.drain(), _READ_TIMEOUT_S)
    except (TimeoutError, ConnectionError):
        pass
    finally:
        writer.close()


async def serve_control(swarm: ControlledSwarm, *, host: str, port: int) -> asyncio.Server:
    """Start the control port on the running loop (the swarm's); the caller closes it."""

    async def client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        await _client(swarm, reader, writer)

    try:
        server = await asyncio.start_server(client, host, port, limit=_MAX_REQUEST_BYTES)
    except OSError as err:
        raise EmulatorError(
            f"control port {host}:{port}: {err.strerror}; pick another --control-port"
        ) from None
    log.info("emulator control port on http://%s:%d", host, server.sockets[0].getsockname()[1])
    return server
