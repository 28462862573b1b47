"""The receive path of the ground station: datagrams -> frames -> messages, a vehicle's first
heartbeat (join), and the telemetry streams asked of each vehicle (bounded requests)."""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.codec import LinkStats, SignatureCheck, split_datagram
from mavlink_bridge.errors import LinkClosedError
from mavlink_bridge.membership import VehicleRecord, address_text, is_vehicle
from mavlink_bridge.mission import Firmware

if TYPE_CHECKING:
    from collections.abc import Callable

    from mavlink_bridge.membership import Membership
    from mavlink_bridge.transport import Transport

__all__ = ["LinkIngest"]

log = logging.getLogger(__name__)
M = mavlink

#: stream requests per vehicle at most, and the gap between two (s)
_STREAM_REQUESTS_MAX = 5
_STREAM_REQUEST_GAP_S = 2.0


class LinkIngest:
    """What comes in on the link (a part of :class:`~mavlink_bridge.link.GroundStation`).

    Uses the station's transport parser, ``stats`` (:class:`~mavlink_bridge.codec.LinkStats`),
    signature check, ``membership`` and telemetry handlers; every message is dispatched on the
    station's event loop.

    Admission: a message is acted on only if its signature is good (signing on) and it comes
    from an admitted vehicle at the address that vehicle is pinned to. A system id is admitted
    by its first HEARTBEAT, if it is a vehicle, not our own id, and on the allow-list
    (``admit_sysids``; ``None``: any); that heartbeat's source address is the vehicle's for
    good. Anything else is counted and dropped: nothing is registered for it (no broadcast
    target, no vehicle, no parser state of a datagram link).
    """

    if TYPE_CHECKING:  # set by GroundStation.__init__
        sysid: int
        admit_sysids: frozenset[int] | None
        request_streams_hz: float
        stats: LinkStats
        _signature: SignatureCheck | None
        _transport: Transport | None
        _mav: Any
        _decoder: Any
        _parsers: dict[Any, Any]
        _peer_of: dict[int, Any]
        _sysids_at: dict[Any, list[int]]
        _vehicles: dict[int, VehicleRecord]
        _membership: Membership
        _handlers: dict[int, Callable[[VehicleRecord, Any], None]]

        def send(self, msg: Any, sysid: int | None = None) -> None: ...

    def _new_parser(self, peer: Any) -> Any:
        p = M.MAVLink(None)
        p.robust_parsing = True
        self._parsers[peer] = p
        return p

    def _vehicle_at(self, peer: Any) -> VehicleRecord | None:
        """The one admitted vehicle pinned to ``peer`` (``None``: none, or several share it,
        as on a serial radio)."""
        sysids = self._sysids_at.get(peer)
        if sysids is None or len(sysids) != 1:
            return None
        return self._vehicles.get(sysids[0])

    def _on_data(self, data: bytes, peer: Any) -> None:
        """Parse a byte stream (TCP, serial) from ``peer`` and handle each message."""
        stats = self.stats
        stats.rx_bytes += len(data)
        stats.rx_datagrams += 1
        parser = self._parsers.get(peer) or self._new_parser(peer)
        msgs = parser.parse_buffer(data)
        if msgs:
            for m in msgs:
                self._on_message(m, peer)
        v = self._vehicle_at(peer)  # after parsing: a heartbeat in it may have pinned its sender
        if v is not None:
            v.counters.datagrams += 1

    def _on_datagram(self, data: bytes, peer: Any) -> None:
        """Handle one UDP datagram (the telemetry hot path; see
        :func:`~mavlink_bridge.codec.split_datagram`). A datagram from an address no admitted
        vehicle is pinned to is only searched for a HEARTBEAT (the one message that can admit
        its sender)."""
        stats = self.stats
        stats.rx_bytes += len(data)
        stats.rx_datagrams += 1
        on_message = self._on_message
        v = self._vehicle_at(peer)
        known = v is not None or peer in self._sysids_at
        if not known:
            stats.stranger_datagrams += 1
        bad = split_datagram(
            data,
            decode=self._decoder.decode,
            stats=stats,
            on_message=lambda m: on_message(m, peer),
            only_msgid=None if known else M.MAVLINK_MSG_ID_HEARTBEAT,
        )
        if v is None and not known:  # its heartbeat may just have admitted (pinned) the sender
            v = self._vehicle_at(peer)
        if v is not None:
            v.counters.datagrams += 1
            v.counters.parse_errors += bad

    def _admits(self, sysid: int) -> bool:
        return sysid != self.sysid and (self.admit_sysids is None or sysid in self.admit_sysids)

    def _on_message(self, m: Any, peer: Any) -> None:
        hdr = m._header
        mid = hdr.msgId
        if mid < 0:
            self.stats.bad_packets += 1
            v = self._vehicle_at(peer)
            if v is not None:
                v.counters.parse_errors += 1
            return
        sysid = hdr.srcSystem
        v = self._vehicles.get(sysid)
        if self._signature is not None and not self._signature.accept(m, self.stats):
            if v is not None:
                v.counters.bad_signatures += 1
            return
        if v is None:
            if mid != M.MAVLINK_MSG_ID_HEARTBEAT or not self._admits(sysid):
                self.stats.unknown_sysid_msgs += 1
                return
            v = self._join(m, peer)
            if v is None:
                self.stats.unknown_sysid_msgs += 1
                return
        elif v.peer is None and mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            self._pin(v, peer)  # after GroundStation.repin: its next heartbeat pins it again
        elif peer != v.peer:
            self.stats.foreign_address_msgs += 1
            self._membership.foreign_address(v, peer, time.monotonic())
            return
        self.stats.rx_msgs += 1
        v.msgs += 1
        last = v.last_seq.get(hdr.srcComponent)
        if last is not None:
            gap = (hdr.seq - last - 1) & 0xFF
            if gap < 128:
                v.lost_msgs += gap
                v.last_seq[hdr.srcComponent] = hdr.seq
        else:
            v.last_seq[hdr.srcComponent] = hdr.seq
        handler = self._handlers.get(mid)
        if handler is not None:
            handler(v, m)

    def _join(self, hb: Any, peer: Any) -> VehicleRecord | None:
        """Admit the sender of a first heartbeat, pinned to ``peer``; ``None``: not a vehicle."""
        now = time.monotonic()
        sysid = hb._header.srcSystem
        if not is_vehicle(hb.type, hb.autopilot):
            return None
        # the address first: a subscriber of the JOINED event may command the vehicle at once
        self._peer_of[sysid] = peer
        self._sysids_at.setdefault(peer, []).append(sysid)
        if self._transport is not None:
            self._transport.admit(peer)
        v = self._membership.join(
            sysid=sysid,
            compid=hb._header.srcComponent,
            mav_type=hb.type,
            autopilot=hb.autopilot,
            now_s=now,
            peer=peer,
        )
        if v is None:  # pragma: no cover - is_vehicle was checked above
            self._unpin(sysid, peer)
            return None
        self._request_streams(v, now)
        return v

    def _pin(self, v: VehicleRecord, peer: Any) -> None:
        v.peer = peer
        self._peer_of[v.sysid] = peer
        self._sysids_at.setdefault(peer, []).append(v.sysid)
        if self._transport is not None:
            self._transport.admit(peer)
        log.info("vehicle %d pinned to %s", v.sysid, address_text(peer))

    def _unpin(self, sysid: int, peer: Any) -> None:
        self._peer_of.pop(sysid, None)
        sysids = self._sysids_at.get(peer)
        if sysids is not None and sysid in sysids:
            sysids.remove(sysid)
            if not sysids:
                del self._sysids_at[peer]
                if self._transport is not None:
                    self._transport.forget(peer)

    def _request_streams(self, v: VehicleRecord, now: float) -> None:
        """ArduPilot sends nothing but HEARTBEAT until streams are asked for: ask on join and
        again (at most 5 times, 2 s apart) while no position has come."""
        if (
            v.firmware is not Firmware.ARDUPILOT
            or self.request_streams_hz <= 0
            or self._transport is None
        ):
            return
        if (
            v.lat_deg is not None
            or v.stream_requests >= _STREAM_REQUESTS_MAX
            or now - v.stream_request_s < _STREAM_REQUEST_GAP_S
        ):
            return
        v.stream_requests += 1
        v.stream_request_s = now
        try:
            self.send(
                self._mav.request_data_stream_encode(
                    v.sysid,
                    v.compid,
                    M.MAV_DATA_STREAM_ALL,
                    max(1, int(self.request_streams_hz)),
                    1,
                ),
                v.sysid,
            )
        except (OSError, LinkClosedError) as err:
            log.warning("vehicle %d: stream request not sent: %s", v.sysid, err)
