"""What an operator does to a flying mission: command one vehicle, abort the mission.

A vehicle of the flying mission whose command is accepted leaves the swarm (its targets are
replanned for the others) and is the operator's: after ``rtl`` or ``land`` the home keeper
follows it until it has landed but never commands it; after ``hold`` it is handed to the
operator (the keeper leaves it alone; abort still brings it home). The same applies to a vehicle
the keeper was bringing home. An abort commands every vehicle of the mission home and reports
which ones accepted.
"""

from __future__ import annotations

import asyncio
from typing import Any

from api.errors import (
    MissionNotFoundError,
    MissionStateError,
    UnknownVehicleError,
    VehicleCommandTimeoutError,
)
from api.fleet.interface import Fleet
from api.mission.flights import COMMAND_TIMEOUT_S, INTERRUPTED, Flights, run_from_row
from api.mission.run import UavState
from api.store import crud
from api.store.mission_store import MissionStore
from api.store.models import Mission, MissionState

__all__ = ["OperatorActions"]

_FINAL_STATES = (
    MissionState.COMPLETED,
    MissionState.INCOMPLETE,
    MissionState.ABORTED,
    MissionState.FAILED,
    INTERRUPTED,
)


class OperatorActions:
    """Operator commands and aborts (see the module docstring)."""

    def __init__(self, *, fleet: Fleet, store: MissionStore, flights: Flights) -> None:
        self.fleet = fleet
        self.store = store
        self.flights = flights

    def mission_of(self, sysid: int) -> str | None:
        """The flying mission vehicle ``sysid`` is part of (None: none)."""
        run = self.flights.active_run()
        return run.mission_id if run is not None and sysid in run.uavs else None

    async def command_vehicle(self, sysid: int, action: str) -> dict[str, Any]:
        """Send ``action`` (rtl, land, hold) to vehicle ``sysid`` and answer its COMMAND_ACK
        (see the module docstring for what an accepted command does to the mission)."""
        from mavlink_bridge.errors import CommandDeniedError, CommandResult

        views = self.fleet.vehicles()
        if sysid not in views:
            raise UnknownVehicleError(
                f"no vehicle {sysid} on the link (on the link: {sorted(views) or 'none'})",
                sysid=sysid,
            )
        try:
            await asyncio.wait_for(self.fleet.command(sysid, action), 2 * COMMAND_TIMEOUT_S)
        except CommandDeniedError as err:
            result = (
                err.result.name if isinstance(err.result, CommandResult) else f"CODE_{err.result}"
            )
            self.store.event(
                "operator_command",
                f"vehicle {sysid} refused {action}: MAV_RESULT_{result}",
                mission_id=self.mission_of(sysid),
                sysid=sysid,
                action=action,
                result=result,
            )
            return {
                "sysid": sysid,
                "action": action,
                "accepted": False,
                "result": result,
                "detail": str(err),
                "mission_id": self.mission_of(sysid),
            }
        except TimeoutError as err:
            raise VehicleCommandTimeoutError(
                f"vehicle {sysid} did not acknowledge {action}: {err or 'no COMMAND_ACK'}",
                sysid=sysid,
                action=action,
            ) from None
        except LookupError:
            raise UnknownVehicleError(f"no vehicle {sysid} on the link", sysid=sysid) from None
        mission_id = self.mission_of(sysid)
        effect = self._operator_took(sysid, action)
        self.store.event(
            "operator_command",
            f"vehicle {sysid} accepted {action}" + (f"; {effect}" if effect else ""),
            mission_id=mission_id,
            sysid=sysid,
            action=action,
            result="ACCEPTED",
        )
        return {
            "sysid": sysid,
            "action": action,
            "accepted": True,
            "result": "ACCEPTED",
            "detail": effect or f"vehicle {sysid}: {action} accepted",
            "mission_id": mission_id,
        }

    def _operator_took(self, sysid: int, action: str) -> str:
        """The mission's side of an accepted operator command."""
        flights = self.flights
        run = flights.active_run()
        if run is None or sysid not in run.uavs:
            return ""
        mid = run.mission_id
        t = run.uavs[sysid]
        flights.operated.setdefault(mid, {})[sysid] = action
        homes = flights.homes(run)
        what = {"rtl": "returns to launch", "land": "lands", "hold": "holds"}[action]
        if action == "hold":
            homes.hand_over(sysid, "the operator holds it")
        else:
            homes.follow(sysid, f"the operator commanded {action.upper()}")
        if t.state not in (UavState.FLYING, UavState.WAITING):
            return f"it {what} on the operator's command"
        t.state = UavState.LEFT
        self.store.save(run)
        self.store.event(
            "left",
            f"vehicle {sysid} left the swarm: the operator commanded {action}; replan its targets",
            mission_id=mid,
            sysid=sysid,
            action=action,
        )
        if run.active():
            flights.spawn_replan(run, f"vehicle {sysid} left (operator {action})")
        else:
            flights.check_done(run)
        return f"it left the swarm and {what}; its targets are replanned"

    async def abort(
        self, mission_id: str, *, reason: str = "aborted by the operator"
    ) -> tuple[Mission, list[dict[str, Any]]]:
        """Command every vehicle of the mission home (held ones too) and end it ``aborted``.
        Returns the mission and each vehicle's acknowledged outcome (``sysid``, ``outcome``,
        ``confirmed``, ``detail``); the ``aborted`` event lists the vehicles that confirmed RTL
        (``rtl``), those that did not (``unconfirmed``: sysid -> why) and every outcome."""
        m = await self.store.db(crud.get_mission, mission_id=mission_id)
        if m is None:
            raise MissionNotFoundError(mission_id)
        if m.state in _FINAL_STATES:
            raise MissionStateError(
                f"mission {mission_id} is already {m.state}", mission_id=mission_id, state=m.state
            )
        run = self.flights.runs.get(mission_id)
        if run is None:
            run = run_from_row(m)
        sysids = [
            t.sysid for t in run.uavs.values() if t.state in (UavState.FLYING, UavState.WAITING)
        ]
        held = self.flights.operated.get(mission_id, {})
        sysids += [s for s, a in held.items() if a == "hold" and s not in sysids]  # home too
        outcomes = await self._return_all(sysids)
        rtl = sorted(o["sysid"] for o in outcomes if o["confirmed"])
        unconfirmed = {
            str(o["sysid"]): f"{o['outcome']}: {o['detail']}"
            for o in outcomes
            if not o["confirmed"]
        }
        for t in run.uavs.values():
            if t.state in (UavState.FLYING, UavState.WAITING):
                t.state = UavState.FINISHED
        self.flights.finish(
            run,
            MissionState.ABORTED,
            reason + (f"; {len(unconfirmed)} vehicles did not confirm RTL" if unconfirmed else ""),
            rtl=rtl,
            unconfirmed=unconfirmed,
            vehicles=outcomes,
        )
        return await self.store.db(crud.get_mission, mission_id=mission_id) or m, outcomes

    async def _return_all(self, sysids: list[int]) -> list[dict[str, Any]]:
        """RTL to every vehicle at once, bounded; each one's outcome as JSON."""
        if not sysids:
            return []
        bound_s = 2 * COMMAND_TIMEOUT_S + 2.0
        try:
            outcomes = await asyncio.wait_for(
                self.fleet.return_all(sysids, timeout_s=COMMAND_TIMEOUT_S), bound_s
            )
        except (TimeoutError, LookupError) as err:
            why = str(err) or type(err).__name__
            return [
                {"sysid": s, "outcome": "failed", "confirmed": False, "detail": why} for s in sysids
            ]
        return [outcomes[s].to_json() for s in sysids if s in outcomes]
