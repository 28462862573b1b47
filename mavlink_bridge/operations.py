"""What the ground station does to a vehicle: mission upload, download and clear
(:mod:`mavlink_bridge.transfer`), commands with their ACKs (:mod:`mavlink_bridge.commands`),
and the flows built of them: arm when ready, fly a mission, fly a replan from its first item."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.errors import (
    BridgeTimeoutError,
    CommandDeniedError,
    LinkClosedError,
    VehicleNotFoundError,
)
from mavlink_bridge.mission import Firmware, MissionItem, first_flight_seq, waypoint_cells
from mavlink_bridge.modes import FlightMode
from mavlink_bridge.transfer import TransferTimeouts, clear, download, upload
from sim.mavlink_enums import MissionType

if TYPE_CHECKING:
    from mavlink_bridge.commands import Commander
    from mavlink_bridge.geodesy import GeoOrigin
    from mavlink_bridge.membership import Membership, VehicleRecord
    from sim.config import Scenario

__all__ = ["VehicleOperations", "CommandOutcome", "OutcomeKind"]

log = logging.getLogger(__name__)
M = mavlink


class OutcomeKind(StrEnum):
    """How one vehicle answered a command sent to several."""

    ACCEPTED = "accepted"  #: COMMAND_ACK ACCEPTED
    DENIED = "denied"  #: COMMAND_ACK with another result (``detail`` names it)
    NO_ACK = "no_ack"  #: no COMMAND_ACK within the timeout and retries
    NOT_ON_LINK = "not_on_link"  #: never heard, or not admitted
    FAILED = "failed"  #: the command could not be sent (``detail`` says why)


@dataclass(frozen=True)
class CommandOutcome:
    """One vehicle's acknowledged outcome of a command (:meth:`VehicleOperations.return_all`).

    :param sysid: the vehicle. :param kind: what it answered.
    :param detail: the result's name or the error, for people.
    """

    sysid: int
    kind: OutcomeKind
    detail: str = ""

    @property
    def confirmed(self) -> bool:
        """Whether the vehicle acknowledged the command as accepted."""
        return self.kind is OutcomeKind.ACCEPTED

    def to_json(self) -> dict[str, object]:
        return {
            "sysid": self.sysid,
            "outcome": self.kind.value,
            "confirmed": self.confirmed,
            "detail": self.detail,
        }


class VehicleOperations:
    """Missions and commands (a part of :class:`~mavlink_bridge.link.GroundStation`).

    Every call has its timeout and bounded retries (the station's ``timeouts``); errors are
    the typed ones of :mod:`mavlink_bridge.errors`.
    """

    if TYPE_CHECKING:  # set by GroundStation.__init__ (and RosterView)
        commands: Commander
        timeouts: TransferTimeouts
        origin: GeoOrigin | None
        scenario: Scenario | None
        _membership: Membership

        @property
        def encoder(self) -> Any: ...

        def send(self, msg: Any, sysid: int | None = None) -> None: ...

        def _vehicle(self, sysid: int) -> VehicleRecord: ...

    async def upload_mission(
        self,
        sysid: int,
        items: Sequence[MissionItem],
        *,
        mission_type: int = MissionType.MISSION,
        cells: Mapping[int, tuple[int, int]] | None = None,
    ) -> None:
        """Upload ``items`` (validated first) to vehicle ``sysid``; raises a
        :class:`~mavlink_bridge.errors.MissionResultError` subclass on an error ACK or
        :class:`~mavlink_bridge.errors.MissionTimeoutError`. ``cells`` (seq -> (row, col) of
        each waypoint, :func:`~mavlink_bridge.mission.waypoint_cells` in the mission's own
        frame) says which cell a MISSION_ITEM_REACHED is a visit of; by default the ground
        station's scenario and origin, where it has them."""
        v = self._vehicle(sysid)
        await upload(self, v, list(items), mission_type=mission_type)
        if mission_type == MissionType.MISSION:
            v.mission = list(items)
            v.mission_finished = False
            v.reached_seqs.clear()
            v.mission_reached = None
            if cells is not None:
                v.mission_cells = dict(cells)
            else:
                v.mission_cells = (
                    waypoint_cells(items, origin=self.origin, scenario=self.scenario)
                    if self.origin is not None and self.scenario is not None
                    else {}
                )

    async def download_mission(
        self, sysid: int, *, mission_type: int = MissionType.MISSION
    ) -> list[MissionItem]:
        """The vehicle's stored mission."""
        return await download(self, self._vehicle(sysid), mission_type=mission_type)

    async def clear_mission(self, sysid: int, *, mission_type: int = MissionType.MISSION) -> None:
        v = self._vehicle(sysid)
        await clear(self, v, mission_type=mission_type)
        if mission_type == MissionType.MISSION:
            v.mission = []
            v.mission_cells = {}

    # ---- commands (see :class:`~mavlink_bridge.commands.Commander`) ----------------------------

    async def command_long(
        self,
        sysid: int,
        command: int,
        params: Sequence[float] = (),
        *,
        timeout_s: float | None = None,
        retries: int | None = None,
    ) -> None:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; raises
        :class:`~mavlink_bridge.errors.CommandDeniedError` or
        :class:`~mavlink_bridge.errors.CommandTimeoutError`."""
        await self.commands.command_long(
            sysid, command, params, timeout_s=timeout_s, retries=retries
        )

    async def arm(self, sysid: int, *, force: bool = False) -> None:
        await self.commands.arm(sysid, force=force)

    async def disarm(self, sysid: int, *, force: bool = False) -> None:
        await self.commands.disarm(sysid, force=force)

    async def set_mode(self, sysid: int, mode: FlightMode | str) -> None:
        """DO_SET_MODE in the vehicle's firmware's terms (PX4 main/sub, ArduCopter number)."""
        await self.commands.set_mode(sysid, mode)

    async def takeoff(self, sysid: int, altitude_m: float) -> None:
        await self.commands.takeoff(sysid, altitude_m)

    async def start_mission(self, sysid: int, *, first_seq: int = 0, last_seq: int = 0) -> None:
        """MISSION_START (300): fly the uploaded mission (last_seq 0: to its end)."""
        self._membership.new_flight(self._vehicle(sysid))
        await self.commands.start_mission(sysid, first_seq=first_seq, last_seq=last_seq)

    async def return_to_launch(self, sysid: int) -> None:
        await self.commands.return_to_launch(sysid)

    async def land(self, sysid: int) -> None:
        await self.commands.land(sysid)

    async def return_all(
        self, sysids: Sequence[int], *, timeout_s: float = 10.0
    ) -> dict[int, CommandOutcome]:
        """NAV_RETURN_TO_LAUNCH to every vehicle at once; each one's acknowledged outcome
        (abort: which vehicles confirmed they are coming home, and which did not). Each
        vehicle's command has its own ack timeout and retries, and the whole call is bounded by
        ``timeout_s``: a vehicle still unanswered then is ``NO_ACK``."""

        async def one(sysid: int) -> CommandOutcome:
            try:
                await asyncio.wait_for(self.return_to_launch(sysid), timeout_s)
            except CommandDeniedError as err:
                name = getattr(err.result, "name", str(err.result))
                return CommandOutcome(sysid, OutcomeKind.DENIED, f"MAV_RESULT_{name}")
            except (BridgeTimeoutError, TimeoutError):
                return CommandOutcome(sysid, OutcomeKind.NO_ACK, f"no COMMAND_ACK in {timeout_s} s")
            except VehicleNotFoundError as err:
                return CommandOutcome(sysid, OutcomeKind.NOT_ON_LINK, str(err))
            except (LinkClosedError, OSError) as err:
                return CommandOutcome(sysid, OutcomeKind.FAILED, str(err))
            return CommandOutcome(sysid, OutcomeKind.ACCEPTED, "MAV_RESULT_ACCEPTED")

        unique = list(dict.fromkeys(int(s) for s in sysids))
        results = await asyncio.gather(*(one(s) for s in unique))
        return {r.sysid: r for r in results}

    async def set_current(
        self, sysid: int, seq: int, *, attempts: int = 3, confirm_s: float = 1.5
    ) -> None:
        """Make ``seq`` the current item, confirmed by MISSION_CURRENT (bounded retries; raises
        :class:`~mavlink_bridge.errors.MissionSetCurrentError`)."""
        await self.commands.set_current(sysid, seq, attempts=attempts, confirm_s=confirm_s)

    async def arm_when_ready(self, sysid: int, *, timeout_s: float = 30.0) -> None:
        """Arm once the vehicle reports itself ready, retrying a refused arm until ``timeout_s``
        (raises :class:`~mavlink_bridge.errors.NotReadyError`)."""
        await self.commands.arm_when_ready(sysid, timeout_s=timeout_s)

    async def fly_mission(self, sysid: int, *, ready_timeout_s: float = 30.0) -> None:
        """Arm (once ready), take off and start the uploaded mission, the way the firmware
        wants it: ArduPilot GUIDED -> arm -> AUTO -> MISSION_START; PX4 (HOLD if it is still in
        RTL or LAND) -> arm -> MISSION_START."""
        v = self._vehicle(sysid)
        if v.firmware is Firmware.ARDUPILOT:
            await self.set_mode(sysid, FlightMode.GUIDED)
            await self.arm_when_ready(sysid, timeout_s=ready_timeout_s)
            await self.set_mode(sysid, FlightMode.MISSION)
        else:
            if v.mode in (FlightMode.RTL, FlightMode.LAND) or (
                v.mode is FlightMode.MISSION and not v.armed
            ):
                # still in the last flight's RTL/LAND on the ground: armed in it, PX4 lands at
                # once and disarms (the second mission's "stalled" round); and PX4 shows
                # AUTO.MISSION again after its mission's RTL: armed in it, it acts on the new
                # mission before its check is done (SITL: "Geofence violation for waypoint 7",
                # "No valid mission available, refusing takeoff", failsafe RTL). Hold first, so
                # that only MISSION_START starts it, retried until PX4 has checked the mission
                await self.set_mode(sysid, FlightMode.HOLD)
            await self.arm_when_ready(sysid, timeout_s=ready_timeout_s)
        await self.start_mission(sysid)

    async def upload_replan(
        self,
        sysid: int,
        items: Sequence[MissionItem],
        *,
        cells: Mapping[int, tuple[int, int]] | None = None,
    ) -> None:
        """Upload a new mission to an airborne vehicle without letting it act on item numbers:
        a vehicle flying its mission is put in HOLD (PX4 AUTO.LOITER, ArduCopter LOITER) first,
        since ArduCopter in AUTO would at once re-read the command at its *current index* of the
        new mission (the new mission's RTL, if the index falls on it). Then :meth:`fly_replanned`."""
        if self._vehicle(sysid).mode is FlightMode.MISSION:
            await self.set_mode(sysid, FlightMode.HOLD)
        await self.upload_mission(sysid, items, cells=cells)

    async def fly_replanned(self, sysid: int) -> None:
        """Fly a mission just uploaded to an airborne vehicle from its first item.

        Neither firmware can be trusted to do so by itself: ArduCopter, in AUTO, re-reads the
        command at its *current index* of the new mission and ignores MISSION_START while a
        mission runs; a vehicle hovering at the end of its last mission stays there. So: the
        current item set to the first flown item (seq 1 on ArduPilot, 0 on PX4) and confirmed by
        MISSION_CURRENT, then mission mode -- whatever item numbers the old mission had."""
        v = self._vehicle(sysid)
        self._membership.new_flight(v)
        await self.set_current(sysid, first_flight_seq(v.firmware or Firmware.PX4))
        await self.set_mode(
            sysid, FlightMode.MISSION
        )  # always: the heartbeat's mode may be a second old
