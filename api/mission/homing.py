"""Every vehicle ends on the ground: bring vehicles home and follow them until they have landed.

A vehicle whose work is done, that leaves on a low battery, or whose mission ended with it still
in the air (ArduCopter hovers in AUTO, PX4 loiters) is *sent home*: :class:`HomeKeeper` commands
RTL unless the vehicle is already in RTL or LAND, re-commands it (bounded) while it is neither,
and follows it until it reports itself disarmed and on the ground. A vehicle that cannot be
followed -- its link is gone, or it did not land within ``timeout_s`` -- is *handed to the
operator*, with an event saying so. A mission is complete only when none is still on its way
(:meth:`HomeKeeper.pending`).

An operator's own command wins over the keeper: a vehicle the operator put in HOLD is handed
over (:meth:`HomeKeeper.hand_over`: never commanded again), and one the operator told to LAND
(or RTL) is only *followed* (:meth:`HomeKeeper.follow`: watched until it has landed, never
re-commanded, whatever mode it is given next).

The keeper knows nothing of missions or HTTP: it is told whom to bring home and why, it is
stepped with the vehicles' views, and it reports what happened through ``event``.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from api.fleet.interface import Fleet, VehicleView

__all__ = ["HomeState", "Homing", "HomeKeeper"]

log = logging.getLogger(__name__)

_HOME_MODES = ("rtl", "land")


class HomeState(StrEnum):
    GOING = "going"  #: commanded (or flying) home, not landed yet
    LANDED = "landed"  #: disarmed on the ground
    HANDED_OVER = "handed_over"  #: could not be followed home: the operator has it


@dataclass
class Homing:
    """One vehicle on its way home."""

    sysid: int
    reason: str
    since_s: float
    state: HomeState = HomeState.GOING
    commands: int = 0
    last_command_s: float = -1e9
    seen_airborne: bool = False
    command: bool = True  #: False: only followed (the operator commanded it), never commanded


class HomeKeeper:
    """Brings vehicles home (see the module docstring).

    :param fleet: the vehicles.
    :param event: ``event(kind, reason, sysid=..., **data)`` writes the mission's event log.
    :param timeout_s: a vehicle not landed this long after being sent home is handed over.
    :param retry_s: a vehicle neither in RTL nor LAND this long after a command gets another.
    :param max_commands: RTL commands at most per vehicle.
    :param command_timeout_s: bound of one RTL command.
    """

    def __init__(
        self,
        *,
        fleet: Fleet,
        event: Callable[..., None],
        timeout_s: float = 600.0,
        retry_s: float = 3.0,
        max_commands: int = 5,
        command_timeout_s: float = 8.0,
    ) -> None:
        self.fleet = fleet
        self.event = event
        self.timeout_s = timeout_s
        self.retry_s = retry_s
        self.max_commands = max_commands
        self.command_timeout_s = command_timeout_s
        self.homing: dict[int, Homing] = {}
        self._busy: set[int] = set()

    def send_home(self, sysid: int, reason: str, *, now_s: float | None = None) -> None:
        """Bring ``sysid`` home (once; a vehicle already on its way keeps its first reason)."""
        h = self.homing.get(sysid)
        if h is not None and h.state is HomeState.GOING:
            return
        self.homing[sysid] = Homing(
            sysid=sysid, reason=reason, since_s=time.monotonic() if now_s is None else now_s
        )
        self.event("sent_home", f"vehicle {sysid}: {reason}; bringing it home", sysid=sysid)

    def follow(self, sysid: int, reason: str, *, now_s: float | None = None) -> None:
        """Watch ``sysid`` until it has landed without ever commanding it (the operator told it
        to land or return); a vehicle already on its way home stops being commanded."""
        h = self.homing.get(sysid)
        if h is not None and h.state is HomeState.GOING:
            h.command = False
            h.reason = reason
            return
        self.homing[sysid] = Homing(
            sysid=sysid,
            reason=reason,
            since_s=time.monotonic() if now_s is None else now_s,
            command=False,
        )
        self.event("followed", f"vehicle {sysid}: {reason}; following it down", sysid=sysid)

    def forget(self, sysid: int) -> None:
        """``sysid`` has work again (re-tasked): it is no longer on its way home."""
        self.homing.pop(sysid, None)

    def hand_over(self, sysid: int, reason: str) -> None:
        """``sysid`` cannot be followed home (e.g. its link is gone): the operator has it."""
        h = self.homing.get(sysid) or Homing(sysid=sysid, reason=reason, since_s=time.monotonic())
        h.state = HomeState.HANDED_OVER
        self.homing[sysid] = h
        self.event("handed_over", f"vehicle {sysid}: {reason}; handed to the operator", sysid=sysid)

    def pending(self, sysids: set[int] | None = None) -> list[int]:
        """Vehicles still on their way home (of ``sysids``, or all)."""
        return sorted(
            s
            for s, h in self.homing.items()
            if h.state is HomeState.GOING and (sysids is None or s in sysids)
        )

    def step(
        self,
        views: dict[int, VehicleView],
        spawn: Callable[[Any], Any],
        *,
        now_s: float | None = None,
    ) -> bool:
        """Follow every vehicle on its way home; ``spawn(coro)`` runs an RTL command in the
        background. Returns whether some vehicle landed or was handed over."""
        now = time.monotonic() if now_s is None else now_s
        changed = False
        for s, h in list(self.homing.items()):
            if h.state is not HomeState.GOING:
                continue
            v = views.get(s)
            if (
                v is None
                or not v.healthy
                and v.last_heartbeat_s is not None
                and v.last_heartbeat_s > 10.0
            ):
                self.hand_over(s, "no link to follow it home (its own failsafe has it)")
                changed = True
                continue
            if v.in_air or v.armed:
                h.seen_airborne = h.seen_airborne or v.in_air
            if not v.armed and not v.in_air:
                h.state = HomeState.LANDED
                changed = True
                self.event(
                    "landed",
                    f"vehicle {s} is on the ground and disarmed",
                    sysid=s,
                    after_s=round(now - h.since_s, 1),
                )
                continue
            if now - h.since_s > self.timeout_s:
                self.hand_over(s, f"not landed {self.timeout_s:.0f} s after it was sent home")
                changed = True
                continue
            if not h.command or v.mode in _HOME_MODES or s in self._busy:
                continue
            if now - h.last_command_s < self.retry_s:
                continue
            if h.commands >= self.max_commands:
                self.hand_over(s, f"refused {h.commands} RTL commands (mode {v.mode})")
                changed = True
                continue
            h.commands += 1
            h.last_command_s = now
            self._busy.add(s)
            spawn(self._rtl(s))
        return changed

    async def _rtl(self, sysid: int) -> None:
        try:
            await asyncio.wait_for(self.fleet.return_to_launch(sysid), self.command_timeout_s)
        except asyncio.CancelledError:
            raise
        except Exception as err:  # retried on the next step, within max_commands
            log.warning("vehicle %d: RTL failed: %s", sysid, err)
        finally:
            self._busy.discard(sysid)
