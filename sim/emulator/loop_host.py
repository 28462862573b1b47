"""Hosting an asyncio service on its own thread: start/stop, ``with``, and bounded calls onto its
loop from any thread.

:class:`~sim.emulator.swarm.EmulatorSwarm` runs either on the caller's event loop
(``astart``/``astop``, ``async with``) or on a thread of its own (``start``/``stop``,
``with``); this base class is the thread form and the one way onto the loop (:meth:`_call`,
which answers within :data:`API_TIMEOUT_S` or raises). A subclass implements ``astart`` (calling
:meth:`_bind_running_loop` first) and ``astop``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
from collections.abc import Callable
from typing import Any, Self, TypeVar

from sim.emulator.types import EmulatorError, EmulatorNotRunningError

__all__ = ["LoopHost", "EmulatorTimeoutError", "API_TIMEOUT_S", "START_TIMEOUT_S"]

T = TypeVar("T")
#: longest wait for the loop to answer one call from another thread
API_TIMEOUT_S = 5.0
#: longest wait for the thread form to come up
START_TIMEOUT_S = 10.0


class EmulatorTimeoutError(EmulatorError, TimeoutError):
    """A wait on the emulator ran past its timeout."""


class LoopHost:
    """The thread form and the thread-safe call of a service on an asyncio loop.

    :param thread_name: name of the thread :meth:`start` runs the loop on.
    """

    def __init__(self, *, thread_name: str) -> None:
        self._thread_name = thread_name
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread_id: int | None = None
        self._thread: threading.Thread | None = None
        self._stop_evt: asyncio.Event | None = None
        self._ready = threading.Event()
        self._start_error: Exception | None = None
        self._running = False

    async def astart(self) -> Self:
        """Start on the running loop (the subclass: bind the loop first, then set up)."""
        raise NotImplementedError

    async def astop(self) -> None:
        """Stop and release everything (the subclass)."""
        raise NotImplementedError

    def _bind_running_loop(self) -> asyncio.AbstractEventLoop:
        """Remember the running loop and its thread (for :meth:`_call`); returns the loop."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._loop_thread_id = threading.get_ident()
        return loop

    def _on_loop_thread(self) -> bool:
        return threading.get_ident() == self._loop_thread_id

    # == the thread form =====================================================================
    def start(self) -> Self:
        """Run on a thread and event loop of its own; returns once :meth:`astart` has (for the
        swarm: every socket bound), or raises what it raised."""
        if self._running or self._thread is not None:
            raise EmulatorError("start(): already started; call stop() first")
        self._ready.clear()
        self._start_error = None
        self._thread = threading.Thread(
            target=self._thread_main, name=self._thread_name, daemon=True
        )
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            raise EmulatorTimeoutError(f"start(): not ready after {START_TIMEOUT_S} s")
        if self._start_error is not None:
            self._thread.join(START_TIMEOUT_S)
            self._thread = None
            raise self._start_error
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread form: :meth:`astop` on the loop, then join the thread."""
        thread, loop, evt = self._thread, self._loop, self._stop_evt
        if thread is None:
            return
        if loop is not None and evt is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(evt.set)
            except RuntimeError:  # the loop closed in between
                pass
        thread.join(timeout_s)
        if thread.is_alive():
            raise EmulatorTimeoutError(
                f"stop(): the emulator thread did not end within {timeout_s} s"
            )
        self._thread = None

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _thread_main(self) -> None:
        loop = asyncio.new_event_loop()
        try:
            loop.run_until_complete(self._serve())
        finally:
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

    async def _serve(self) -> None:
        self._stop_evt = asyncio.Event()
        try:
            await self.astart()
        except Exception as err:  # handed to start(), which re-raises it on the caller's thread
            self._start_error = err
            self._ready.set()
            return
        self._ready.set()
        try:
            await self._stop_evt.wait()
        finally:
            await self.astop()

    # == onto the loop ========================================================================
    def _call(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(*args)`` on the loop's thread, its result or its exception here; raises
        :class:`EmulatorTimeoutError` after :data:`API_TIMEOUT_S`."""
        loop = self._loop
        if not self._running or loop is None:
            raise EmulatorNotRunningError("the swarm is not running; call start() first")
        if self._on_loop_thread():
            return fn(*args)
        fut: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            try:
                fut.set_result(fn(*args))
            except Exception as err:  # handed to the calling thread, which re-raises it
                fut.set_exception(err)

        loop.call_soon_threadsafe(run)
        try:
            return fut.result(timeout=API_TIMEOUT_S)
        except concurrent.futures.TimeoutError:
            raise EmulatorTimeoutError(
                f"{fn.__name__}: no answer from the emulator loop in {API_TIMEOUT_S} s"
            ) from None
