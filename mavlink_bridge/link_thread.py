"""Telemetry first: a private event loop in its own thread for the MAVLink link.

A service that runs the ground station in the same event loop as its HTTP server processes
heartbeats only when the HTTP handlers let it: under load (hundreds of concurrent clients) a
heartbeat can wait seconds in the loop's queue and the vehicle is declared lost although it
was heard on time. :class:`LinkThread` gives the link an event loop of its own, in a daemon
thread: the ground station's receive path, heartbeat, watch, transfers and commands run there,
and the service awaits them from its own loop with :meth:`LinkThread.call`. With the GIL the
two threads share one core's worth of Python, but the link's loop gets its turn every switch
interval (5 ms) however busy the HTTP side is, instead of after every pending HTTP callback.

Typical use::

    link = LinkThread(name="mavlink-link")
    link.start()
    gs = GroundStation(url)
    await link.call(gs.start)           # from the service's loop
    await link.call(gs.upload_mission, 1, items)
    link.post(callback, arg)            # run a plain callback in the link thread
    await link.call(gs.close)
    await asyncio.to_thread(link.stop)
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import logging
import threading
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from mavlink_bridge.errors import LinkClosedError

__all__ = ["LinkThread"]

log = logging.getLogger(__name__)
T = TypeVar("T")


class LinkThread:
    """An asyncio event loop in a daemon thread (see the module docstring).

    :param name: the thread's name (shows in ``py-spy`` and logs).
    :param start_timeout_s: how long :meth:`start` waits for the loop to run.
    """

    def __init__(self, *, name: str = "mavlink-link", start_timeout_s: float = 5.0) -> None:
        self.name = name
        self.start_timeout_s = start_timeout_s
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        if self._loop is None:
            raise LinkClosedError(f"link thread {self.name!r} is not running; call start() first")
        return self._loop

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def in_thread(self) -> bool:
        """Whether the caller runs in the link thread."""
        return self._thread is not None and threading.current_thread() is self._thread

    def start(self) -> LinkThread:
        """Start the thread and its loop (returns once the loop runs)."""
        if self.running:
            return self
        self._ready.clear()
        self._thread = threading.Thread(target=self._main, name=self.name, daemon=True)
        self._thread.start()
        if not self._ready.wait(self.start_timeout_s):
            raise LinkClosedError(
                f"link thread {self.name!r} did not start in {self.start_timeout_s} s"
            )
        return self

    def _main(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        loop.call_soon(self._ready.set)
        try:
            loop.run_forever()
        finally:
            try:
                pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
                for t in pending:
                    t.cancel()
                if pending:
                    loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
                loop.run_until_complete(loop.shutdown_asyncgens())
            finally:
                loop.close()
                self._loop = None

    def submit(
        self, fn: Callable[..., Awaitable[T]], *args: Any, **kwargs: Any
    ) -> concurrent.futures.Future[T]:
        """Schedule ``fn(*args, **kwargs)`` (a coroutine function) on the link's loop."""

        async def run() -> T:
            return await fn(*args, **kwargs)

        return asyncio.run_coroutine_threadsafe(run(), self.loop)

    async def call(self, fn: Callable[..., Awaitable[T]], *args: Any, **kwargs: Any) -> T:
        """Await ``fn(*args, **kwargs)`` run on the link's loop, from another loop. Cancelling
        the caller cancels the call in the link thread. From the link thread itself, it is
        simply awaited."""
        if self.in_thread():
            return await fn(*args, **kwargs)
        return await asyncio.wrap_future(self.submit(fn, *args, **kwargs))

    def post(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run a plain callable in the link thread, soon (no result)."""
        self.loop.call_soon_threadsafe(fn, *args)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop (its remaining tasks are cancelled) and join the thread."""
        loop, thread = self._loop, self._thread
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(loop.stop)
            except RuntimeError:  # closed in between
                pass
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                log.warning("link thread %r did not stop in %s s", self.name, timeout_s)
        self._thread = None
