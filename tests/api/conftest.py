"""Fixtures for the service tests: an app on a temporary database, with no vehicles
(:class:`api.fleet.NullFleet`) or with the built-in emulator over loopback MAVLink."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient

from api.config import Settings
from api.fleet import NullFleet
from api.main import create_app
from planner.base import Planner, register_planner

API_KEY = "test-key-0123456789"
AUTH = {"Authorization": f"Bearer {API_KEY}"}


@register_planner("test-hover")
class HoverPlanner(Planner):
    """Every UAV stays where it is: the smallest legal planner (tests only)."""

    def actions(self, core):  # noqa: D102
        return np.zeros((core.B, core.U), dtype=np.int64)


def make_settings(tmp_path, **kw) -> Settings:
    base = dict(
        database_url=f"sqlite:///{tmp_path / 'swarmplan.db'}",
        api_keys=[API_KEY],
        planner="greedy",
        mavlink_url="udpin://127.0.0.1:0",
        _env_file=None,
    )
    base.update(kw)
    return Settings(**base)


@pytest.fixture
def settings(tmp_path) -> Settings:
    return make_settings(tmp_path)


@pytest.fixture
def client(settings) -> Iterator[TestClient]:
    app = create_app(settings, fleet_factory=lambda s: NullFleet())
    with TestClient(app) as c:
        yield c


def _wait_for(what, pred, *, timeout_s: float, period_s: float = 0.05):
    """Poll ``pred`` until it returns something truthy (returned), at most ``timeout_s``."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(period_s)


@pytest.fixture
def wait_for():
    return _wait_for


@pytest.fixture
def auth() -> dict[str, str]:
    return dict(AUTH)


@pytest.fixture
def settings_factory(tmp_path):
    return lambda **kw: make_settings(tmp_path, **kw)
