"""``/ws``: a WebSocket that streams telemetry frames (``{"type": "telemetry", "vehicles": [...]}``),
mission progress and every event (``{"type": "event", "event": {...}}``) as JSON text frames.

A client that reads too slowly loses its oldest frames; the loop never waits for it.
"""

from __future__ import annotations

import asyncio
import contextlib

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

router = APIRouter(tags=["telemetry"])


@router.websocket("/ws")
async def stream(ws: WebSocket) -> None:
    control = ws.app.state.control
    await ws.accept()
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
