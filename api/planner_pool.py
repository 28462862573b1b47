"""The planners the service plans with: loaded once per (name, scenario), called under a bound.

A planner keeps the frame it solved on itself (pomo, exact), so one planner object never plans
twice at once: a preview, a new mission and a replan that share a cached planner take turns.
Every call runs in a worker thread under ``settings.plan_timeout_s``; past it the caller gets a
:class:`~api.errors.PlanTimeoutError` at once (the thread finishes on its own and its plan is
dropped: Python cannot stop a thread).
"""

from __future__ import annotations

import asyncio
import logging
import threading
from typing import Any

from api.config import Settings
from api.errors import PlanTimeoutError
from sim.config import Scenario
from sim.errors import SwarmplanError

__all__ = ["PlannerPool"]

log = logging.getLogger(__name__)

#: planners kept at most; past it the cache starts again (a service sees few scenarios)
_MAX_CACHED = 32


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

    def get(self, name: str, scenario: Scenario) -> Any:
        """The planner ``name`` for ``scenario`` (made once, then cached)."""
        from planner.base import get_planner

        key = (name, scenario.model_dump_json())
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

    def _plan_with(self, planner: Any, state: Any) -> Any:
        lock = self._locks.setdefault(id(planner), threading.Lock())
        with lock:
            return planner.plan(state)

    async def plan(self, name: str, scenario: Scenario, state: Any) -> Any:
        """``planner.plan(state)`` of the planner ``name`` for ``scenario``, in a worker thread,
        one call at a time per planner, within ``settings.plan_timeout_s`` (else
        :class:`~api.errors.PlanTimeoutError`)."""
        planner = self.get(name, scenario)
        bound_s = self.settings.plan_timeout_s
        try:
            return await asyncio.wait_for(
                asyncio.to_thread(self._plan_with, planner, state), bound_s
            )
        except TimeoutError:
            raise PlanTimeoutError(
                f"planner {name!r} did not plan within {bound_s:g} s (SWARMPLAN_PLAN_TIMEOUT_S); "
                "use a smaller grid, fewer slots or a faster planner",
                planner=name,
                timeout_s=bound_s,
            ) from None
