"""Fan-out of telemetry, progress and events to the WebSocket clients."""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

__all__ = ["Hub"]


class Hub:
    """Fan-out of telemetry and events to WebSocket clients; a slow client loses its oldest
    messages (counted in :attr:`dropped`), never slows the loop."""

    def __init__(self, maxsize: int = 256) -> None:
        self._subs: set[asyncio.Queue[dict[str, Any]]] = set()
        self._maxsize = maxsize
        self.dropped = 0

    @property
    def has_subscribers(self) -> bool:
        """Whether any client listens (a publisher may skip building a frame nobody reads)."""
        return bool(self._subs)

    @property
    def subscribers(self) -> int:
        """How many clients listen."""
        return len(self._subs)

    def subscribe(self) -> asyncio.Queue[dict[str, Any]]:
        q: asyncio.Queue[dict[str, Any]] = asyncio.Queue(self._maxsize)
        self._subs.add(q)
        return q

    def unsubscribe(self, q: asyncio.Queue[dict[str, Any]]) -> None:
        self._subs.discard(q)

    def publish(self, msg: dict[str, Any]) -> None:
        for q in list(self._subs):
            if q.full():
                with contextlib.suppress(asyncio.QueueEmpty):
                    q.get_nowait()
                    self.dropped += 1
            q.put_nowait(msg)
