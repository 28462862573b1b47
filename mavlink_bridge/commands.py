"""Commands to one vehicle, each with its COMMAND_ACK, timeout and bounded retries.

:class:`Commander` sends ``COMMAND_LONG`` through the ground station's ``send`` and waits for
the matching ``COMMAND_ACK`` on the vehicle's command inbox (filled by the telemetry side);
``IN_PROGRESS`` extends the wait, any other result than ``ACCEPTED`` raises
:class:`~mavlink_bridge.errors.CommandDeniedError`, silence past the retries
:class:`~mavlink_bridge.errors.CommandTimeoutError`. On top of it: arm, disarm, modes, takeoff,
mission start, RTL and land, in each firmware's terms.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.errors import (
    CommandDeniedError,
    CommandTimeoutError,
    ConfigError,
    MissionSetCurrentError,
    NotReadyError,
)
from mavlink_bridge.membership import VehicleRecord
from mavlink_bridge.mission import Firmware, MavCmd
from mavlink_bridge.modes import FlightMode, set_mode_params
from mavlink_bridge.readiness import Readiness
from sim.mavlink_enums import CommandResult

__all__ = ["Commander", "FORCE_MAGIC"]

M = mavlink

#: COMPONENT_ARM_DISARM p2 that forces arming or disarming past the checks
FORCE_MAGIC = 21196.0
#: longest a PX4 vehicle is given to check a mission just uploaded before MISSION_START (s)
MISSION_CHECK_S = 5.0
#: wait between MISSION_STARTs refused while PX4 checks the mission (s)
MISSION_CHECK_RETRY_S = 0.1
#: PX4's answers to a MISSION_START before its mission check is done
_NOT_CHECKED_YET = (CommandResult.DENIED, CommandResult.TEMPORARILY_REJECTED)


class Commander:
    """Commands over a ground station's link.

    :param send: ``send(msg, sysid)`` of the ground station.
    :param encoder: the pymavlink encoder (our sysid and compid).
    :param vehicle: ``vehicle(sysid)`` -> its :class:`VehicleRecord` (raises if unknown).
    :param readiness: ``readiness(sysid)`` -> whether it may be armed, and why not.
    :param command_s: wait for one COMMAND_ACK; :param command_retries: resends.
    :param command_in_progress_s: wait after an ``IN_PROGRESS`` ack.
    """

    def __init__(
        self,
        *,
        send: Callable[[Any, int], None],
        encoder: Any,
        vehicle: Callable[[int], VehicleRecord],
        readiness: Callable[[int], Readiness],
        command_s: float,
        command_retries: int,
        command_in_progress_s: float,
    ) -> None:
        self._send = send
        self._mav = encoder
        self._vehicle = vehicle
        self._readiness = readiness
        self.command_s = command_s
        self.command_retries = command_retries
        self.command_in_progress_s = command_in_progress_s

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
        :class:`CommandDeniedError` or :class:`CommandTimeoutError`."""
        v = self._vehicle(sysid)
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        timeout_s = self.command_s if timeout_s is None else timeout_s
        retries = self.command_retries if retries is None else retries
        t0 = time.monotonic()
        async with v.command_lock:
            q: asyncio.Queue = asyncio.Queue()
            v.command_inbox = q
            try:
                for attempt in range(retries + 1):
                    self._send(
                        self._mav.command_long_encode(
                            sysid, v.compid, int(command), min(attempt, 255), *p
                        ),
                        sysid,
                    )
                    deadline = time.monotonic() + timeout_s
                    while True:
                        remaining = deadline - time.monotonic()
                        if remaining <= 0:
                            break
                        try:
                            ack = await asyncio.wait_for(q.get(), remaining)
                        except TimeoutError:
                            break
                        if ack.command != int(command):
                            continue
                        if ack.result == CommandResult.IN_PROGRESS:
                            deadline = time.monotonic() + self.command_in_progress_s
                            continue
                        if ack.result == CommandResult.ACCEPTED:
                            return
                        raise CommandDeniedError(
                            sysid=sysid,
                            command=int(command),
                            result=int(ack.result),
                            params=tuple(p),
                        )
                elapsed = time.monotonic() - t0
                raise CommandTimeoutError(
                    f"vehicle {sysid}: no COMMAND_ACK for command {int(command)} after {retries + 1} tries"
                    f" in {elapsed:.2f} s",
                    sysid=sysid,
                    command=int(command),
                    elapsed_s=elapsed,
                    retries=retries,
                )
            finally:
                v.command_inbox = None

    async def arm(self, sysid: int, *, force: bool = False) -> None:
        await self.command_long(
            sysid, MavCmd.COMPONENT_ARM_DISARM, (1.0, FORCE_MAGIC if force else 0.0)
        )

    async def disarm(self, sysid: int, *, force: bool = False) -> None:
        await self.command_long(
            sysid, MavCmd.COMPONENT_ARM_DISARM, (0.0, FORCE_MAGIC if force else 0.0)
        )

    async def set_mode(self, sysid: int, mode: FlightMode | str) -> None:
        """DO_SET_MODE in the vehicle's firmware's terms (PX4 main/sub, ArduCopter number)."""
        mode = FlightMode(mode)
        v = self._vehicle(sysid)
        fw = v.firmware or Firmware.PX4
        try:
            params = set_mode_params(fw, mode)
        except KeyError:
            raise ConfigError(f"mode {mode.value}: {fw.value} has no such mode") from None
        v.commanded[mode] = time.monotonic()
        await self.command_long(sysid, MavCmd.DO_SET_MODE, params)

    async def takeoff(self, sysid: int, altitude_m: float) -> None:
        await self.command_long(
            sysid, MavCmd.NAV_TAKEOFF, (0, 0, 0, math.nan, math.nan, math.nan, float(altitude_m))
        )

    async def start_mission(
        self,
        sysid: int,
        *,
        first_seq: int = 0,
        last_seq: int = 0,
        check_s: float = MISSION_CHECK_S,
        retry_s: float = MISSION_CHECK_RETRY_S,
    ) -> None:
        """MISSION_START: fly the uploaded mission (last_seq 0: to its end).

        PX4 takes a mission as valid only once its navigator has checked it, some time after
        the upload's MISSION_ACK; until then it answers ``DENIED`` ("Mission start denied! No
        valid mission"). On PX4 a ``DENIED`` or ``TEMPORARILY_REJECTED`` is therefore retried
        every ``retry_s`` for at most ``check_s`` in all; then the last refusal is raised
        (:class:`CommandDeniedError`). ArduPilot answers at once, and its refusal is final.
        """
        params = (float(first_seq), float(last_seq))
        v = self._vehicle(sysid)
        if v.firmware is Firmware.ARDUPILOT:
            await self.command_long(sysid, MavCmd.MISSION_START, params)
            return
        deadline = time.monotonic() + check_s
        while True:
            try:
                await self.command_long(sysid, MavCmd.MISSION_START, params)
                return
            except CommandDeniedError as err:
                if err.result not in _NOT_CHECKED_YET or time.monotonic() + retry_s > deadline:
                    raise
            await asyncio.sleep(retry_s)

    async def return_to_launch(self, sysid: int) -> None:
        self._vehicle(sysid).commanded[FlightMode.RTL] = time.monotonic()
        await self.command_long(sysid, MavCmd.NAV_RETURN_TO_LAUNCH)

    async def set_current(
        self, sysid: int, seq: int, *, attempts: int = 3, confirm_s: float = 1.5
    ) -> None:
        """Make ``seq`` the current mission item and wait until the vehicle confirms it.

        Sends ``MAV_CMD_DO_SET_MISSION_CURRENT`` (PX4 >= 1.14, ArduPilot >= 4.3); where the
        vehicle answers ``UNSUPPORTED`` or nothing, the older ``MISSION_SET_CURRENT`` message.
        Confirmed by a MISSION_CURRENT with that seq, or a MISSION_ITEM_REACHED of it or a later
        item, received after the request. At most ``attempts`` tries of ``confirm_s`` each; then
        :class:`~mavlink_bridge.errors.MissionSetCurrentError`.
        """
        v = self._vehicle(sysid)
        t0 = time.monotonic()
        use_message = False
        for attempt in range(attempts):
            sent_s = time.monotonic()
            if not use_message:
                try:
                    await self.command_long(
                        sysid, MavCmd.DO_SET_MISSION_CURRENT, (float(seq),), retries=0
                    )
                except CommandDeniedError as err:
                    if err.result != CommandResult.UNSUPPORTED:
                        raise MissionSetCurrentError(
                            f"vehicle {sysid}: refused to set the current item to {seq}: {err}",
                            sysid=sysid,
                            seq=seq,
                            elapsed_s=time.monotonic() - t0,
                            retries=attempt,
                        ) from err
                    use_message = True
                except CommandTimeoutError:
                    use_message = True
            if use_message:
                self._send(self._mav.mission_set_current_encode(sysid, v.compid, int(seq)), sysid)
            deadline = sent_s + confirm_s
            while time.monotonic() < deadline:
                if (v.mission_current == seq and v.mission_current_s >= sent_s) or any(
                    s >= seq and t >= sent_s for s, t in v.reached_s.items()
                ):
                    return
                await asyncio.sleep(0.02)
        elapsed = time.monotonic() - t0
        raise MissionSetCurrentError(
            f"vehicle {sysid}: current item {seq} not confirmed by MISSION_CURRENT after {attempts} tries in "
            f"{elapsed:.2f} s (it reports {v.mission_current})",
            sysid=sysid,
            seq=seq,
            elapsed_s=elapsed,
            retries=attempts - 1,
        )

    async def arm_when_ready(
        self, sysid: int, *, timeout_s: float = 30.0, retry_s: float = 1.0
    ) -> None:
        """Wait until the vehicle reports itself ready (:mod:`mavlink_bridge.readiness`), then
        arm; an arm it refuses is retried every ``retry_s`` until ``timeout_s`` has passed in all,
        then :class:`~mavlink_bridge.errors.NotReadyError` with the vehicle's last reason."""
        t0 = time.monotonic()
        deadline = t0 + timeout_s
        tries = 0
        last: str | None = None
        while True:
            r = self._readiness(sysid)
            last = r.reason or last
            if r.ready:
                tries += 1
                try:
                    await self.arm(sysid)
                    return
                except CommandDeniedError as err:
                    v = self._vehicle(sysid)
                    last = f"arm refused ({err}){': ' + v.prearm_text if v.prearm_text else ''}"
                    if time.monotonic() + retry_s > deadline:
                        break
                    await asyncio.sleep(retry_s)
                    continue
            if time.monotonic() >= deadline:
                break
            await asyncio.sleep(0.05)
        elapsed = time.monotonic() - t0
        raise NotReadyError(
            f"vehicle {sysid}: not ready to arm after {elapsed:.1f} s ({tries} arm tries): {last}",
            sysid=sysid,
            reason=last,
            elapsed_s=elapsed,
            retries=max(0, tries - 1),
        )

    async def land(self, sysid: int) -> None:
        self._vehicle(sysid).commanded[FlightMode.LAND] = time.monotonic()
        await self.command_long(sysid, MavCmd.NAV_LAND, (0, 0, 0, math.nan, math.nan, math.nan, 0))
