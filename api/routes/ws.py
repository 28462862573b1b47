"""``/ws``: a WebSocket that streams telemetry frames (``{"type": "telemetry", "vehicles": [...]}``),
mission progress and every event (``{"type": "event", "event": {...}}``) as JSON text frames.

A client that reads too slowly loses its oldest frames; the loop never waits for it.

It is a read: with keys configured it needs one (unless ``SWARMPLAN_PUBLIC_READS``), as
``Authorization: Bearer KEY`` or, from a browser (which cannot set that header on a WebSocket),
as the subprotocol ``swarmplan.key.<base64url of the key>`` beside ``swarmplan``.
"""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, Depends, WebSocket, WebSocketDisconnect

from api.deps import require_ws_read_key

router = APIRouter(tags=["telemetry"])


@router.websocket("/ws", dependencies=[Depends(require_ws_read_key)])
async def stream(ws: WebSocket) -> None:
    control = ws.app.state.control
    offered = ws.scope.get("subprotocols") or []
    await ws.accept(subprotocol="swarmplan" if "swarmplan" in offered else None)
    q = control.hub.subscribe()
    try:
        await ws.send_json(
            {
                "type": "hello",
                "vehicles": [control.vehicle_public(v) for v in control.fleet.vehicles().values()],
            }
        )
        while True:
            msg = await q.get()
            await asyncio.wait_for(ws.send_json(msg), timeout=5.0)
    except (WebSocketDisconnect, TimeoutError, RuntimeError):
        pass
    finally:
        control.hub.unsubscribe(q)
        with contextlib.suppress(Exception):
            await ws.close()
