"""The mission protocol, ground-station side: upload, download and clear.

Per the MAVLink mission protocol (``MISSION_COUNT`` -> ``MISSION_REQUEST_INT`` ... ->
``MISSION_ACK``; download its mirror image): the first answer is awaited ``handshake_s`` (1.5 s),
each later one ``item_s`` (0.25 s); on a timeout the last message is resent, at most
``max_retries`` (5) times in a row, and the retry count starts again whenever the transfer moves
on. Duplicate requests are answered with the item requested; a request for an item before
the highest one asked for is stale (a vehicle asks in order and holds every earlier item) and
is not answered: PX4 answers an item that reaches it after its transfer ended with "IGN
MISSION_ITEM: No transfer" and MISSION_ACK ERROR. Such a generic ERROR after the last item was
sent is checked by resending the last item (PX4 ACKs a duplicate of it again), at most
``max_retries`` times; one that answers a resent item (the vehicle gave up on the transfer
while we retried) restarts the transfer like a stall; one that answers an item sent once is
the vehicle's refusal, a typed error. Legacy
``MISSION_REQUEST`` (ArduPilot) is answered with ``MISSION_ITEM_INT`` (ArduPilot accepts it,
and the int form keeps coordinates exact); a legacy ``MISSION_ITEM`` in a download is
converted. An error ``MISSION_ACK`` raises its typed error naming the vehicle and the item.

A transfer that stalls past its retries *after* the vehicle answered is restarted from the
handshake, at most ``transfer_attempts`` times in all (a vehicle restarts an upload on a new
``MISSION_COUNT`` from the same peer): on a link losing 20 % of packets each way a single
item needs more than 6 tries about once in 450 items, so a 7 x 26-message swarm upload would
otherwise fail one time in three. A vehicle that never answers fails after the first attempt,
in ``handshake_s * (1 + max_retries)`` (9 s by default).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.errors import (
    ConfigError,
    MissionResultError,
    MissionTimeoutError,
    mission_result_error,
)
from mavlink_bridge.membership import VehicleRecord
from mavlink_bridge.mission import GLOBAL_FRAMES, MissionItem, validate_mission
from sim.mavlink_enums import MissionResult, MissionType

__all__ = ["upload", "download", "clear", "TransferTimeouts", "TransferLink"]

log = logging.getLogger(__name__)
M = mavlink


@dataclass(frozen=True)
class TransferTimeouts:
    """Timeouts and retry bounds (the mission protocol's defaults).

    :param handshake_s: wait for the first answer (MISSION_COUNT / first request / ACK).
    :param item_s: wait for the next request or item.
    :param max_retries: resends of one message before giving up (the spec: 5).
    :param transfer_attempts: whole transfers tried when one stalls *after* the vehicle has
        answered (a dead link fails after the first: handshake_s * (1 + max_retries)).
    :param command_s: wait for a COMMAND_ACK; :param command_retries: resends of a command.
    :param command_in_progress_s: wait after an ``IN_PROGRESS`` ack.
    """

    handshake_s: float = 1.5
    item_s: float = 0.25
    max_retries: int = 5
    transfer_attempts: int = 3
    command_s: float = 1.0
    command_retries: int = 3
    command_in_progress_s: float = 10.0

    def __post_init__(self) -> None:
        if self.handshake_s <= 0 or self.item_s <= 0 or self.command_s <= 0:
            raise ConfigError("timeouts must be > 0 s")
        if self.max_retries < 0 or self.transfer_attempts < 1 or self.command_retries < 0:
            raise ConfigError("retries must be >= 0 and transfer_attempts >= 1")

    @property
    def dead_link_bound_s(self) -> float:
        """Longest a transfer to a silent vehicle can take before its typed timeout."""
        return self.handshake_s * (1 + self.max_retries)


class TransferLink(Protocol):
    """What a transfer needs of the ground station (:class:`~mavlink_bridge.link.GroundStation`
    is one): the encoder of its messages, its timeouts, and a send to one vehicle."""

    timeouts: TransferTimeouts

    @property
    def encoder(self) -> Any: ...

    def send(self, msg: Any, sysid: int | None = None) -> None: ...


_REQ = (M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_REQUEST)
_ITEM = (M.MAVLINK_MSG_ID_MISSION_ITEM_INT, M.MAVLINK_MSG_ID_MISSION_ITEM)
_ACK = M.MAVLINK_MSG_ID_MISSION_ACK
_COUNT = M.MAVLINK_MSG_ID_MISSION_COUNT


class _Stalled(Exception):
    """A transfer ran out of retries after the vehicle had answered, or the vehicle said it
    has no transfer (internal)."""

    def __init__(self, err: MissionTimeoutError | MissionResultError) -> None:
        self.err = err


async def _next(q: asyncio.Queue, timeout_s: float) -> Any | None:
    try:
        return await asyncio.wait_for(q.get(), timeout_s)
    except TimeoutError:
        return None


def _item_msg(gs: TransferLink, v: VehicleRecord, it: MissionItem, mission_type: int) -> Any:
    return gs.encoder.mission_item_int_encode(
        v.sysid,
        v.compid,
        it.seq,
        it.frame,
        it.command,
        it.current,
        it.autocontinue,
        it.param1,
        it.param2,
        it.param3,
        it.param4,
        it.x,
        it.y,
        it.z,
        mission_type,
    )


async def _run(
    gs: TransferLink,
    v: VehicleRecord,
    once: Callable[[asyncio.Queue[Any]], Awaitable[Any]],
    what: str,
) -> Any:
    attempts = gs.timeouts.transfer_attempts
    async with v.mission_lock:
        for attempt in range(attempts):
            q: asyncio.Queue = asyncio.Queue()
            v.mission_inbox = q
            try:
                return await once(q)
            except _Stalled as st:
                if attempt == attempts - 1:
                    raise st.err from None
                log.info(
                    "vehicle %d: mission %s stalled at item %s; restarting (%d/%d)",
                    v.sysid,
                    what,
                    st.err.item,
                    attempt + 2,
                    attempts,
                )
            finally:
                v.mission_inbox = None
    raise AssertionError("unreachable")


async def upload(
    gs: TransferLink, v: VehicleRecord, items: list[MissionItem], *, mission_type: int = 0
) -> None:
    """Upload ``items`` to ``v`` (see the module docstring)."""
    # the vehicle's firmware decides what seq 0 means: a PX4-convention mission sent to
    # ArduPilot would lose its first item to "home", so the convention is checked too
    validate_mission(
        items,
        sysid=v.sysid,
        firmware=v.firmware if mission_type == MissionType.MISSION else None,
        require_current=mission_type
        == MissionType.MISSION,  # fence and rally items have no current one
    )
    to = gs.timeouts
    count = len(items)
    msgs = [_item_msg(gs, v, it, mission_type) for it in items]

    async def once(q: asyncio.Queue) -> None:
        t0 = time.monotonic()
        count_msg = gs.encoder.mission_count_encode(v.sysid, v.compid, count, mission_type)
        gs.send(count_msg, v.sysid)
        last: int | None = None  # seq last sent; None: the COUNT
        highest = -1
        retries = 0
        answered = False
        probes = 0  # last items resent to ask a vehicle that said "no transfer"
        resent = False  # whether the item sent last had been sent before
        timeout = to.handshake_s
        while True:
            m = await _next(q, timeout)
            if m is None:
                retries += 1
                if retries > to.max_retries:
                    err = MissionTimeoutError(
                        f"vehicle {v.sysid}: mission upload timed out waiting for "
                        f"{'the first request' if last is None else f'the request after item {last}'}"
                        f" ({to.max_retries} retries, {time.monotonic() - t0:.2f} s)",
                        sysid=v.sysid,
                        item=last,
                        elapsed_s=time.monotonic() - t0,
                        retries=retries - 1,
                    )
                    if answered:
                        raise _Stalled(err)
                    raise err
                if last is None:
                    gs.send(count_msg, v.sysid)
                else:
                    gs.send(msgs[last], v.sysid)
                    resent = True
                continue
            mid = m._header.msgId
            if getattr(m, "mission_type", 0) != mission_type:
                continue
            if mid == _ACK:
                if m.type == MissionResult.ACCEPTED:
                    if highest == count - 1:
                        log.debug(
                            "vehicle %d: %d items uploaded in %.3f s",
                            v.sysid,
                            count,
                            time.monotonic() - t0,
                        )
                        return
                    continue  # a stale ACCEPTED (a duplicate of an earlier transfer's)
                if not answered and m.type == MissionResult.OPERATION_CANCELLED:
                    continue  # the cancel of an earlier transfer, before ours was answered
                refused = mission_result_error(
                    sysid=v.sysid, item=last, result=int(m.type), operation="upload"
                )
                if answered and m.type == MissionResult.ERROR:
                    # PX4 answers an item that reaches it outside a transfer with a generic
                    # ERROR ("IGN MISSION_ITEM: No transfer"): it may hold every item already
                    # (its ACCEPTED lost; a duplicate of the last item is ACKed again), or it
                    # gave up on our transfer while we were resending (its own timeout). An
                    # ERROR for an item sent once, mid-transfer, is the vehicle's refusal.
                    if highest == count - 1 and probes < to.max_retries:
                        probes += 1
                        gs.send(msgs[count - 1], v.sysid)
                        continue
                    if resent:
                        raise _Stalled(refused)
                raise refused
            if mid in _REQ:
                seq = m.seq
                answered = True
                if not 0 <= seq < count:
                    log.debug("vehicle %d requested seq %d of %d; ignored", v.sysid, seq, count)
                    continue
                if seq < highest:
                    # stale (duplicated or reordered): the vehicle asks in order and holds
                    # every item before the highest it asked for; answered after the vehicle
                    # has finished, PX4 would warn "IGN MISSION_ITEM: No transfer"
                    continue
                gs.send(msgs[seq], v.sysid)
                last = seq
                resent = seq <= highest
                if seq > highest:
                    highest = seq
                    retries = 0
                timeout = to.item_s

    await _run(gs, v, once, "upload")


def _from_msg(m: Any) -> MissionItem:
    if m._header.msgId == M.MAVLINK_MSG_ID_MISSION_ITEM_INT:
        x, y = int(m.x), int(m.y)
    else:
        scale = 1e7 if m.frame in GLOBAL_FRAMES else 1.0
        x, y = int(round(m.x * scale)), int(round(m.y * scale))
    return MissionItem(
        seq=int(m.seq),
        command=int(m.command),
        frame=int(m.frame),
        param1=float(m.param1),
        param2=float(m.param2),
        param3=float(m.param3),
        param4=float(m.param4),
        x=x,
        y=y,
        z=float(m.z),
        current=int(m.current),
        autocontinue=int(m.autocontinue),
        mission_type=int(getattr(m, "mission_type", 0)),
    )


async def download(
    gs: TransferLink, v: VehicleRecord, *, mission_type: int = 0
) -> list[MissionItem]:
    """The vehicle's stored items (see the module docstring)."""
    to = gs.timeouts

    async def once(q: asyncio.Queue) -> list[MissionItem]:
        t0 = time.monotonic()
        req_list = gs.encoder.mission_request_list_encode(v.sysid, v.compid, mission_type)
        gs.send(req_list, v.sysid)
        count: int | None = None
        items: list[MissionItem] = []
        retries = 0
        timeout = to.handshake_s
        while True:
            m = await _next(q, timeout)
            if m is None:
                retries += 1
                if retries > to.max_retries:
                    seq = None if count is None else len(items)
                    err = MissionTimeoutError(
                        f"vehicle {v.sysid}: mission download timed out waiting for "
                        f"{'MISSION_COUNT' if count is None else f'item {seq} of {count}'}"
                        f" ({to.max_retries} retries, {time.monotonic() - t0:.2f} s)",
                        sysid=v.sysid,
                        item=seq,
                        elapsed_s=time.monotonic() - t0,
                        retries=retries - 1,
                    )
                    if count is not None:
                        raise _Stalled(err)
                    raise err
                if count is None:
                    gs.send(req_list, v.sysid)
                else:
                    gs.send(
                        gs.encoder.mission_request_int_encode(
                            v.sysid, v.compid, len(items), mission_type
                        ),
                        v.sysid,
                    )
                continue
            mid = m._header.msgId
            if getattr(m, "mission_type", 0) != mission_type:
                continue
            if mid == _ACK:
                if m.type != MissionResult.ACCEPTED:
                    raise mission_result_error(
                        sysid=v.sysid,
                        item=len(items) if count else None,
                        result=int(m.type),
                        operation="download",
                    )
                continue
            if mid == _COUNT:
                if count is not None:
                    continue  # a duplicate
                count = int(m.count)
                if count == 0:
                    gs.send(
                        gs.encoder.mission_ack_encode(v.sysid, v.compid, 0, mission_type), v.sysid
                    )
                    return []
            elif mid in _ITEM:
                if count is None or m.seq != len(items):
                    continue  # a duplicate or out of order: wait for the one asked for
                items.append(_from_msg(m))
                if len(items) == count:
                    gs.send(
                        gs.encoder.mission_ack_encode(v.sysid, v.compid, 0, mission_type), v.sysid
                    )
                    return items
            else:
                continue
            retries = 0
            timeout = to.item_s
            gs.send(
                gs.encoder.mission_request_int_encode(v.sysid, v.compid, len(items), mission_type),
                v.sysid,
            )

    return await _run(gs, v, once, "download")


async def clear(gs: TransferLink, v: VehicleRecord, *, mission_type: int = 0) -> None:
    """MISSION_CLEAR_ALL and its ACK."""
    to = gs.timeouts

    async def once(q: asyncio.Queue) -> None:
        t0 = time.monotonic()
        msg = gs.encoder.mission_clear_all_encode(v.sysid, v.compid, mission_type)
        for _attempt in range(to.max_retries + 1):
            gs.send(msg, v.sysid)
            deadline = time.monotonic() + to.handshake_s
            while (remaining := deadline - time.monotonic()) > 0:
                m = await _next(q, remaining)
                if m is None:
                    break
                if m._header.msgId != _ACK or getattr(m, "mission_type", 0) != mission_type:
                    continue
                if m.type == MissionResult.ACCEPTED:
                    return
                raise mission_result_error(
                    sysid=v.sysid, item=None, result=int(m.type), operation="clear"
                )
        raise MissionTimeoutError(
            f"vehicle {v.sysid}: no MISSION_ACK to MISSION_CLEAR_ALL after "
            f"{to.max_retries} retries ({time.monotonic() - t0:.2f} s)",
            sysid=v.sysid,
            elapsed_s=time.monotonic() - t0,
            retries=to.max_retries,
        )

    await _run(gs, v, once, "clear")
