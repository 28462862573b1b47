"""The planner pool: every planner call within ``plan_timeout_s`` (issue 12 §3), one call at a
time per planner object; a request whose planning runs past the bound is a 422 at once."""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Any

import numpy as np
from fastapi.testclient import TestClient

from api.errors import PlanTimeoutError
from api.fleet.interface import NullFleet
from api.main import create_app
from api.mission.planner_pool import PlannerPool
from planner.base import Planner, register_planner
from sim.config import Scenario
from tests.api.conftest import AUTH

#: how long the slow planner takes per decision (s); its frame has many decisions
_STEP_S = 0.05


@register_planner("test-slow-pool")
class SlowPlanner(Planner):
    """Hovers, slowly: a frame of the paper's scenario takes ~slots x 0.05 s (tests only)."""

    def actions(self, core):  # noqa: D102
        time.sleep(_STEP_S)
        return np.zeros((core.B, core.U), dtype=np.int64)


class _Sleeper:
    """A planner whose ``plan`` sleeps ``sleep_s`` and counts how many calls overlap."""

    def __init__(self, sleep_s: float) -> None:
        self.sleep_s = sleep_s
        self.running = 0
        self.most = 0
        self._guard = threading.Lock()

    def plan(self, state: Any) -> str:
        with self._guard:
            self.running += 1
            self.most = max(self.most, self.running)
        time.sleep(self.sleep_s)
        with self._guard:
            self.running -= 1
        return "plan"


def _pool(settings_factory, planner: _Sleeper, **kw) -> PlannerPool:
    pool = PlannerPool(settings_factory(**kw))
    pool.get = lambda name, scenario, **_: planner  # type: ignore[method-assign]
    return pool


def test_a_planner_call_past_the_bound_raises_at_once(settings_factory):
    slow = _Sleeper(1.5)
    pool = _pool(settings_factory, slow, plan_timeout_s=0.2)

    async def call() -> tuple[PlanTimeoutError, float]:
        t0 = time.monotonic()
        try:
            await pool.plan("slow", Scenario(), None)
        except PlanTimeoutError as err:
            return err, time.monotonic() - t0
        raise AssertionError("no PlanTimeoutError")

    err, took_s = asyncio.run(call())  # (the run then waits for the sleeping thread)
    assert err.planner == "slow" and err.timeout_s == 0.2
    assert "SWARMPLAN_PLAN_TIMEOUT_S" in str(err)
    assert took_s < 1.2, took_s  # the bound, not the planner's 1.5 s


def test_one_call_at_a_time_per_planner(settings_factory):
    slow = _Sleeper(0.1)
    pool = _pool(settings_factory, slow, plan_timeout_s=10.0)

    async def three() -> list[Any]:
        return await asyncio.gather(*(pool.plan("slow", Scenario(), None) for _ in range(3)))

    assert asyncio.run(three()) == ["plan"] * 3
    assert slow.most == 1


def test_a_request_whose_planning_runs_past_the_bound_is_a_422(settings_factory):
    settings = settings_factory(plan_timeout_s=0.3)
    with TestClient(create_app(settings, fleet_factory=lambda s: NullFleet()), headers=AUTH) as c:
        t0 = time.monotonic()
        r = c.post("/missions", json={"planner": "test-slow-pool", "start": False, "slots": 20})
        took_s = time.monotonic() - t0
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["type"].endswith("/plan-timeout") and "0.3 s" in body["detail"], body
        assert took_s < 0.3 + 2.0, took_s
        assert c.get("/missions").json()["count"] == 0  # nothing stored


def test_exact_searches_within_the_call_bound(settings_factory):
    # a timed-out call's thread would run on: exact's own limit ends its search first
    pool = PlannerPool(settings_factory(plan_timeout_s=5.0))
    assert pool.get("exact", Scenario()).time_limit_s == 4.0
    assert PlannerPool(settings_factory()).get("exact", Scenario()).time_limit_s == 60.0


class _Counting:
    """A planner that counts its calls and answers a fresh plan of greedy each time."""

    deterministic = True

    def __init__(self, scenario: Scenario) -> None:
        from planner.base import get_planner

        self.inner = get_planner("greedy", scenario)
        self.calls = 0

    def plan(self, state: Any) -> Any:
        self.calls += 1
        return self.inner.plan(state)


def test_a_deterministic_planner_is_asked_once_per_scenario_and_state(settings_factory):
    from planner.base import SwarmState

    sc = Scenario()
    counting = _Counting(sc)
    pool = PlannerPool(settings_factory())
    pool.get = lambda name, scenario, **_: counting  # type: ignore[method-assign]
    moved = SwarmState(cells={0: (1, 1), 1: (0, 0)}, slot=3)

    async def plans() -> list[Any]:
        return [
            await pool.plan("greedy", sc, None),
            await pool.plan("greedy", sc, None),
            await pool.plan("greedy", sc, moved),
            await pool.plan("greedy", sc, moved),
        ]

    a, b, c, d = asyncio.run(plans())
    assert counting.calls == 2 and pool.memo_hits == 2
    assert a.to_json() == b.to_json()
    assert _routes(a) == _routes(counting.inner.plan(None))
    assert c.to_json() == d.to_json()
    assert _routes(c) == _routes(counting.inner.plan(moved))
    assert _routes(a) != _routes(c)
    b.predicted["energy_j"] = -1.0  # a copy: the memo's plan is not changed through it
    assert asyncio.run(pool.plan("greedy", sc, None)).to_json() == a.to_json()


def test_a_planner_that_is_not_deterministic_is_asked_every_time(settings_factory):
    slow = _Sleeper(0.0)
    pool = _pool(settings_factory, slow)

    async def twice() -> None:
        await pool.plan("slow", Scenario(), None)
        await pool.plan("slow", Scenario(), None)

    asyncio.run(twice())
    assert pool.plans_computed == 2 and pool.memo_hits == 0


def test_the_memo_is_bounded(settings_factory, monkeypatch):
    import api.mission.planner_pool as pp
    from planner.base import SwarmState

    monkeypatch.setattr(pp, "_MAX_MEMO", 3)
    sc = Scenario()
    counting = _Counting(sc)
    pool = PlannerPool(settings_factory())
    pool.get = lambda name, scenario, **_: counting  # type: ignore[method-assign]
    states = [SwarmState(cells={0: (0, k)}) for k in range(5)]

    async def run() -> None:
        for s in states:
            await pool.plan("greedy", sc, s)
        await pool.plan("greedy", sc, states[0])  # evicted: planned again

    asyncio.run(run())
    assert len(pool._memo) == 3 and counting.calls == 6


def _routes(plan: Any) -> tuple[Any, ...]:
    return tuple((u.id, tuple(map(tuple, u.cells))) for u in plan.uavs), plan.predicted


def test_the_shipped_deterministic_planners_repeat_their_plans():
    from planner.base import get_planner

    sc = Scenario()
    for name in ("greedy", "lawnmower", "pomo"):
        p = get_planner(name, sc)
        assert p.deterministic, name
        assert _routes(p.plan(None)) == _routes(get_planner(name, sc).plan(None)), name
    assert not get_planner("meta", sc).deterministic
