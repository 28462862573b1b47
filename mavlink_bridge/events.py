"""Swarm events for the service: a vehicle joined, left, rejoined, or finished its mission, or
another address spoke with its system id.

:class:`EventHub` delivers each :class:`SwarmEvent` to every subscriber: callbacks (called in
the event loop, errors logged, never raised into the link) and async iterators, each with its
own bounded queue (a slow consumer loses its oldest events, counted in ``dropped``, rather
than stalling telemetry).
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

__all__ = ["EventKind", "LeaveReason", "SwarmEvent", "EventHub"]

log = logging.getLogger(__name__)


class EventKind(StrEnum):
    JOINED = "joined"  # first heartbeat of a new sysid
    LEFT = "left"  # see LeaveReason
    REJOINED = "rejoined"  # a vehicle that left is back (heartbeat again / recharged)
    MISSION_FINISHED = "mission_finished"  # last item reached or mission state COMPLETE
    #: messages with an admitted vehicle's sysid came from an address it is not pinned to
    #: (refused, not switched to: a vehicle is pinned to the address of its first heartbeat)
    ADDRESS_REFUSED = "address_refused"


class LeaveReason(StrEnum):
    HEARTBEAT_LOST = "heartbeat_lost"
    LOW_BATTERY = "low_battery"
    UNCOMMANDED_RTL = "uncommanded_rtl"
    UNCOMMANDED_LAND = "uncommanded_land"


@dataclass(frozen=True)
class SwarmEvent:
    """:param time_s: ``time.monotonic()`` when the bridge saw it.
    :param reason: why a vehicle left (LEFT) or what it left for (REJOINED)."""

    kind: EventKind
    sysid: int
    time_s: float
    reason: LeaveReason | None = None
    detail: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind.value,
            "sysid": self.sysid,
            "time_s": self.time_s,
            "reason": self.reason.value if self.reason else None,
            "detail": self.detail,
        }


class EventHub:
    """Fan-out of events to callbacks and async iterators."""

    def __init__(self, *, queue_size: int = 1000) -> None:
        self._callbacks: list[Callable[[SwarmEvent], Any]] = []
        self._queues: list[asyncio.Queue[SwarmEvent | None]] = []
        self._queue_size = queue_size
        self.history: list[SwarmEvent] = []
        self.dropped = 0

    def subscribe(self, callback: Callable[[SwarmEvent], Any]) -> Callable[[], None]:
        """Call ``callback(event)`` for each event (a coroutine function's result is scheduled);
        returns a function that unsubscribes."""
        self._callbacks.append(callback)

        def unsubscribe() -> None:
            if callback in self._callbacks:
                self._callbacks.remove(callback)

        return unsubscribe

    async def stream(self) -> AsyncIterator[SwarmEvent]:
        """Events from now on, until the hub closes."""
        q: asyncio.Queue[SwarmEvent | None] = asyncio.Queue(self._queue_size)
        self._queues.append(q)
        try:
            while True:
                ev = await q.get()
                if ev is None:
                    return
                yield ev
        finally:
            if q in self._queues:
                self._queues.remove(q)

    def publish(self, event: SwarmEvent) -> None:
        log.info(
            "event %s sysid=%d %s",
            event.kind.value,
            event.sysid,
            event.reason.value if event.reason else "",
        )
        self.history.append(event)
        if len(self.history) > 10_000:
            del self.history[:5_000]
        for q in list(self._queues):
            if q.full():
                q.get_nowait()
                self.dropped += 1
            q.put_nowait(event)
        for cb in list(self._callbacks):
            try:
                res = cb(event)
                if asyncio.iscoroutine(res):
                    asyncio.ensure_future(res)
            except Exception:  # a subscriber's bug must not break the link
                log.exception("event callback %r failed", cb)

    def close(self) -> None:
        for q in list(self._queues):
            if q.full():
                q.get_nowait()
            q.put_nowait(None)
