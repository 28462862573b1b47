"""Fixtures of the bridge tests: a lossy UDP proxy, loopback ports, the plan and origin.

:class:`LossyUdpProxy` sits between vehicles and the ground station. Vehicles send to
``proxy.port``; for each vehicle address the proxy opens its own socket towards the ground
station (like a NAT), so the ground station still sees one address per vehicle. Each datagram,
in each direction, is dropped with probability ``loss``, sent twice with ``duplicate`` and held
back 5-30 ms (so later ones overtake it) with ``reorder``. It runs in its own thread so that it
serves asyncio code and the emulator's thread alike; all randomness is one seeded generator.
"""

from __future__ import annotations

import heapq
import selectors
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))


class LossyUdpProxy:
    def __init__(
        self,
        upstream: tuple[str, int],
        *,
        loss: float = 0.0,
        duplicate: float = 0.0,
        reorder: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.upstream = upstream
        self.loss = loss
        self.duplicate = duplicate
        self.reorder = reorder
        self.rng = np.random.default_rng(seed)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.front.setblocking(False)
        self.port = self.front.getsockname()[1]
        self._backs: dict[tuple[str, int], socket.socket] = {}
        self._vehicle_of: dict[socket.socket, tuple[str, int]] = {}
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.front, selectors.EVENT_READ)
        self._held: list[tuple[float, int, socket.socket, bytes, tuple[str, int]]] = []
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-proxy", daemon=True)
        self.counts = {"in": 0, "dropped": 0, "duplicated": 0, "reordered": 0}

    def set(
        self,
        *,
        loss: float | None = None,
        duplicate: float | None = None,
        reorder: float | None = None,
    ) -> None:
        if loss is not None:
            self.loss = loss
        if duplicate is not None:
            self.duplicate = duplicate
        if reorder is not None:
            self.reorder = reorder

    def start(self) -> LossyUdpProxy:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        for s in [self.front, *self._backs.values()]:
            s.close()
        self._sel.close()

    def __enter__(self) -> LossyUdpProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _emit(self, sock: socket.socket, data: bytes, dest: tuple[str, int]) -> None:
        self.counts["in"] += 1
        r = self.rng.random(3)
        if r[0] < self.loss:
            self.counts["dropped"] += 1
            return
        copies = 2 if r[1] < self.duplicate else 1
        if copies == 2:
            self.counts["duplicated"] += 1
        for _ in range(copies):
            if r[2] < self.reorder:
                self.counts["reordered"] += 1
                self._n += 1
                heapq.heappush(
                    self._held,
                    (
                        time.monotonic() + float(self.rng.uniform(0.005, 0.03)),
                        self._n,
                        sock,
                        data,
                        dest,
                    ),
                )
            else:
                try:
                    sock.sendto(data, dest)
                except OSError:
                    pass

    def _run(self) -> None:
        while not self._stop.is_set():
            timeout = 0.05
            if self._held:
                timeout = max(0.0, min(timeout, self._held[0][0] - time.monotonic()))
            for key, _ in self._sel.select(timeout):
                sock = key.fileobj
                while True:
                    try:
                        data, addr = sock.recvfrom(65536)  # type: ignore[union-attr]
                    except (BlockingIOError, OSError):
                        break
                    if sock is self.front:
                        back = self._backs.get(addr)
                        if back is None:
                            back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                            back.bind(("127.0.0.1", 0))
                            back.setblocking(False)
                            self._backs[addr] = back
                            self._vehicle_of[back] = addr
                            self._sel.register(back, selectors.EVENT_READ)
                        self._emit(back, data, self.upstream)
                    else:
                        self._emit(self.front, data, self._vehicle_of[sock])  # type: ignore[index]
            now = time.monotonic()
            while self._held and self._held[0][0] <= now:
                _, _, sock, data, dest = heapq.heappop(self._held)
                try:
                    sock.sendto(data, dest)
                except OSError:
                    pass


@pytest.fixture
def lossy_proxy():
    """Factory: ``lossy_proxy(upstream_port, loss=..., duplicate=..., reorder=..., seed=...)``;
    every proxy made is stopped after the test."""
    made: list[LossyUdpProxy] = []

    def make(upstream_port: int, **kw) -> LossyUdpProxy:
        p = LossyUdpProxy(("127.0.0.1", upstream_port), **kw).start()
        made.append(p)
        return p

    yield make
    for p in made:
        p.stop()


@pytest.fixture
def scenario():
    from sim.config import Scenario

    return Scenario()


@pytest.fixture
def origin():
    from mavlink_bridge.geodesy import GeoOrigin

    return GeoOrigin(47.397742, 8.545594, 488.0)
