"""Shared fixtures of the emulator tests: loopback only, ephemeral ports, every wait bounded."""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest

from sim.emulator import EmulatorSwarm
from sim.emulator.testing import HOME, RawGcs


@pytest.fixture
def gcs() -> Iterator[RawGcs]:
    g = RawGcs()
    yield g
    g.close()


@pytest.fixture
def make_swarm(gcs: RawGcs) -> Iterator[Callable[..., EmulatorSwarm]]:
    """``make_swarm(n, **kwargs)``: a started swarm streaming to the ``gcs`` fixture."""
    started: list[EmulatorSwarm] = []

    def make(n: int = 1, **kwargs) -> EmulatorSwarm:
        kwargs.setdefault("base_port", 0)
        kwargs.setdefault("gcs_port", gcs.port)
        kwargs.setdefault("speedup", 50.0)
        kwargs.setdefault("home_lat_lon", HOME)
        sw = EmulatorSwarm(n, **kwargs)
        sw.start()
        started.append(sw)
        gcs.discover(list(sw.ports))
        return sw

    yield make
    for sw in started:
        sw.stop()
    assert [sw.tick_errors for sw in started] == [0] * len(started), "a tick raised (see the log)"
