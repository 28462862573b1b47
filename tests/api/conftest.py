"""Fixtures for the service tests: an app on a temporary database, with no vehicles
(:class:`api.fleet.interface.NullFleet`) or with the built-in emulator over loopback MAVLink.

**Both databases.** The tests of the modules in :data:`BOTH_DATABASES`, those named in
:data:`BOTH_DATABASES_TESTS`, and any test marked ``@pytest.mark.both_databases``, run twice: on SQLite (``[sqlite]``) and on PostgreSQL
(``[postgresql]``, marked ``postgresql``: ``-m "not postgresql"`` leaves that half out), each on
a fresh database of its own. The PostgreSQL server is the one ``SWARMPLAN_TEST_POSTGRES_URL``
names (an admin URL that may ``CREATE DATABASE``; ``.ci/run`` starts one and exports it), else a
throwaway one this session starts (:mod:`tests.pg`, when ``initdb`` is on PATH), else that half
is skipped with the reason. Every other test runs on SQLite only.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from api.config import Settings
from api.fleet.interface import NullFleet
from api.main import create_app
from planner.base import Planner, register_planner
from tests.pg import PostgresUnavailable, ThrowawayPostgres, create_database, drop_database

#: the admin URL of a PostgreSQL server for the tests (unset: start a throwaway one)
POSTGRES_URL_ENV = "SWARMPLAN_TEST_POSTGRES_URL"
#: test modules whose every test that builds a service runs on both databases: the REST API
#: (idempotency included), PostgreSQL's own, the restart ones
BOTH_DATABASES = frozenset({"test_rest", "test_postgres"})
#: single tests elsewhere that run on both: a restart mid-mission with the emulator (the
#: mission is still flying in the database; the new service reconciles it)
BOTH_DATABASES_TESTS = frozenset(
    {"test_closed_loop.py::test_shutdown_mid_mission_cancels_every_task"}
)
DATABASES = ("sqlite", "postgresql")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "both_databases: run the test on SQLite and on PostgreSQL (tests/api)"
    )
    config.addinivalue_line("markers", "postgresql: the PostgreSQL half of a both-database test")


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "db_backend" not in metafunc.fixturenames:
        return
    module = metafunc.module.__name__.rsplit(".", 1)[-1]
    test = f"{module}.py::{metafunc.function.__name__}"
    if (
        module in BOTH_DATABASES
        or test in BOTH_DATABASES_TESTS
        or metafunc.definition.get_closest_marker("both_databases")
    ):
        metafunc.parametrize(
            "db_backend",
            [
                pytest.param("sqlite", id="sqlite"),
                pytest.param("postgresql", id="postgresql", marks=pytest.mark.postgresql),
            ],
            indirect=True,
        )


@pytest.fixture(scope="session")
def postgres_admin_url() -> Iterator[str]:
    """An admin URL of a PostgreSQL server (see the module's docstring), or a skip."""
    url = os.environ.get(POSTGRES_URL_ENV, "").strip()
    if url:
        yield url
        return
    try:
        pg = ThrowawayPostgres().start()
    except PostgresUnavailable as err:
        pytest.skip(f"PostgreSQL half skipped: {err}; or set {POSTGRES_URL_ENV}")
    try:
        yield pg.admin_url
    finally:
        pg.stop()


@pytest.fixture
def db_backend(request: pytest.FixtureRequest) -> str:
    """``sqlite`` or ``postgresql`` (parametrised for :data:`BOTH_DATABASES`; else sqlite)."""
    return str(getattr(request, "param", "sqlite"))


@pytest.fixture
def database_url(request: pytest.FixtureRequest, db_backend: str, tmp_path) -> Iterator[str]:
    """A fresh, empty database of this test, kept for all the services it starts."""
    if db_backend == "sqlite":
        yield f"sqlite:///{tmp_path / 'swarmplan.db'}"
        return
    admin = request.getfixturevalue("postgres_admin_url")
    url = create_database(admin)
    try:
        yield url
    finally:
        drop_database(admin, url)


API_KEY = "test-key-0123456789"
AUTH = {"Authorization": f"Bearer {API_KEY}"}


@register_planner("test-hover")
class HoverPlanner(Planner):
    """Every UAV stays where it is: the smallest legal planner (tests only)."""

    def actions(self, core):  # noqa: D102
        return np.zeros((core.B, core.U), dtype=np.int64)


def make_settings(database_url: str, **kw: Any) -> Settings:
    base: dict[str, Any] = dict(
        database_url=database_url,
        api_keys=[API_KEY],
        planner="greedy",
        mavlink_url="udpin://127.0.0.1:0",
        _env_file=None,
    )
    base.update(kw)
    return Settings(**base)


@pytest.fixture
def settings(database_url) -> Settings:
    return make_settings(database_url)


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
def settings_factory(database_url):
    return lambda **kw: make_settings(database_url, **kw)


def take_every_replan(monkeypatch) -> None:
    """Every replan is taken, whatever its J: for the tests of the replan's mechanics (latency,
    uploads, a refused upload); whether a replan is worth taking is tested in
    tests/api/mission/test_flown_as_planned.py (a weak replanner's plan may be declined)."""

    def take(run, state, roster, plan_json, *, reason, event):
        return 0.0, None

    monkeypatch.setattr("api.mission.flights.judge_replan", take)
