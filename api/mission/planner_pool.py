"""The planners the service plans with: loaded once per (name, scenario), called under a bound.

A planner keeps the frame it solved on itself (pomo, exact), so one planner object never plans
twice at once: a preview, a new mission and a replan that share a cached planner take turns.
Every call runs in a worker thread under ``settings.plan_timeout_s``; past it the caller gets a
:class:`~api.errors.PlanTimeoutError` at once (the thread finishes on its own and its plan is
dropped: Python cannot stop a thread).

A planner that says it is ``deterministic`` (the same scenario and state give the same plan:
greedy, lawnmower, pomo with its fixed sampling seed) is asked once per (scenario, state): the
pool keeps its last :data:`_MAX_MEMO` plans and hands out copies, so a repeated preview or the
same mission posted again costs no planning (``tests/api/mission/test_planner_pool.py`` holds a memo
hit equal to a fresh plan).
"""

from __future__ import annotations

import asyncio
import logging
import pickle
import threading
from collections import OrderedDict
from typing import Any

from api.config import Settings
from api.errors import PlanTimeoutError
from sim.config import Scenario
from sim.errors import SwarmplanError

__all__ = ["PlannerPool"]

log = logging.getLogger(__name__)

#: planners kept at most; past it the cache starts again (a service sees few scenarios)
_MAX_CACHED = 32
#: plans of deterministic planners kept (a plan is a few kB)
_MAX_MEMO = 256


def state_key(state: Any) -> tuple[Any, ...]:
    """A hashable form of a :class:`~planner.base.SwarmState` (``None``: the frame's start)."""
    if state is None:
        return ()
    rem = state.remaining_demand
    return (
        tuple(sorted(state.cells.items())),
        int(state.slot),
        None if rem is None else tuple(sorted(rem.items())),
        tuple(sorted(state.visited)),
        tuple(sorted(state.time_used_s.items())),
        tuple(sorted(state.battery_fraction.items())),
    )


class PlannerPool:
    """Cached planners and bounded calls (see the module docstring).

    :param settings: the service settings (default and fallback planner, checkpoint, bound).
    """

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.default_planner = settings.planner
        #: why the configured planner is not the one in use ("" when it is)
        self.note = ""
        self._planners: dict[tuple[str, str], Any] = {}
        self._locks: dict[int, threading.Lock] = {}
        self._memo: OrderedDict[tuple[Any, ...], bytes] = OrderedDict()
        self._memo_lock = threading.Lock()
        #: plans answered from the memo, and plans computed (since the pool was made)
        self.memo_hits = 0
        self.plans_computed = 0

    def load_default(self) -> str:
        """Load the default planner for the paper's scenario (checkpoints are read here); fall
        back to ``settings.fallback_planner`` with a logged reason when it cannot be loaded."""
        from planner.base import planner_names

        names = planner_names()
        for name in (self.settings.planner, self.settings.fallback_planner):
            if name not in names:
                self.note = f"planner {name!r} is not available (known: {', '.join(names)})"
                log.warning(self.note)
                continue
            try:
                self.get(name, Scenario())
            except Exception as err:  # a missing or broken checkpoint must not stop the service
                self.note = f"planner {name!r} failed to load: {err}"
                log.warning(self.note)
                continue
            self.default_planner = name
            return name
        raise SwarmplanError(
            f"no planner can be loaded: {self.note}; set SWARMPLAN_PLANNER to one of "
            f"{', '.join(names)}"
        )

    def get(self, name: str, scenario: Scenario, *, scenario_json: str | None = None) -> Any:
        """The planner ``name`` for ``scenario`` (made once, then cached; ``scenario_json``:
        ``scenario.model_dump_json()`` where the caller has it already)."""
        from planner.base import get_planner

        key = (name, scenario_json if scenario_json is not None else scenario.model_dump_json())
        p = self._planners.get(key)
        if p is None:
            kwargs: dict[str, Any] = {}
            if self.settings.policy_checkpoint is not None and name == self.settings.planner:
                kwargs["checkpoint"] = self.settings.policy_checkpoint
            if (
                name == "exact"
            ):  # its own search stops before the call's bound: no thread left running
                kwargs["time_limit_s"] = min(60.0, 0.8 * self.settings.plan_timeout_s)
            try:
                p = get_planner(name, scenario, **kwargs)
            except TypeError:
                p = get_planner(name, scenario)
            if len(self._planners) > _MAX_CACHED:
                self._planners.clear()
                self._locks.clear()
            self._planners[key] = p
        return p

    def _plan_with(self, planner: Any, state: Any, memo_key: tuple[Any, ...] | None) -> Any:
        lock = self._locks.setdefault(id(planner), threading.Lock())
        with lock:
            plan = planner.plan(state)
        self.plans_computed += 1
        if memo_key is not None:
            with self._memo_lock:
                self._memo[memo_key] = pickle.dumps(plan, protocol=pickle.HIGHEST_PROTOCOL)
                while len(self._memo) > _MAX_MEMO:
                    self._memo.popitem(last=False)
        return plan

    def _memo_get(self, key: tuple[Any, ...]) -> Any:
        with self._memo_lock:
            blob = self._memo.get(key)
            if blob is None:
                return None
            self._memo.move_to_end(key)
            self.memo_hits += 1
        return pickle.loads(blob)  # a copy: the caller may change it

    async def plan(self, name: str, scenario: Scenario, state: Any) -> Any:
        """``planner.plan(state)`` of the planner ``name`` for ``scenario``, in a worker thread,
        one call at a time per planner, within ``settings.plan_timeout_s`` (else
        :class:`~api.errors.PlanTimeoutError`)."""
        sc_json = scenario.model_dump_json()
        planner = self.get(name, scenario, scenario_json=sc_json)
        memo_key = None
        if getattr(planner, "deterministic", False):
            memo_key = (name, sc_json, state_key(state))
            hit = self._memo_get(memo_key)
            if hit is not None:
                return hit
        bound_s = self.settings.plan_timeout_s
        try:
            return await asyncio.wait_for(
                asyncio.to_thread(self._plan_with, planner, state, memo_key), bound_s
            )
        except TimeoutError:
            raise PlanTimeoutError(
                f"planner {name!r} did not plan within {bound_s:g} s (SWARMPLAN_PLAN_TIMEOUT_S); "
                "use a smaller grid, fewer slots or a faster planner",
                planner=name,
                timeout_s=bound_s,
            ) from None
