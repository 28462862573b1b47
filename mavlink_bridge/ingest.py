"""The receive path of the ground station: datagrams -> frames -> messages, a vehicle's first
heartbeat (join), and the telemetry streams asked of each vehicle (bounded requests)."""

from __future__ import annotations

import logging
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.codec import split_datagram
from mavlink_bridge.errors import LinkClosedError
from mavlink_bridge.membership import VehicleRecord
from mavlink_bridge.mission import Firmware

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
    caller's event loop.
    """

    def _new_parser(self, peer: Any) -> M.MAVLink:
        p = M.MAVLink(None)
        p.robust_parsing = True
        self._parsers[peer] = p
        return p

    def _on_data(self, data: bytes, peer: Any) -> None:
        """Parse a byte stream (TCP, serial) from ``peer`` and handle each message."""
        self.stats.rx_bytes += len(data)
        parser = self._parsers.get(peer) or self._new_parser(peer)
        msgs = parser.parse_buffer(data)
        if msgs:
            for m in msgs:
                self._on_message(m, peer)

    def _on_datagram(self, data: bytes, peer: Any) -> None:
        """Handle one UDP datagram (the telemetry hot path; see :func:`~mavlink_bridge.codec.split_datagram`)."""
        self.stats.rx_bytes += len(data)
        on_message = self._on_message
        split_datagram(
            data,
            decode=self._decoder.decode,
            stats=self.stats,
            on_message=lambda m: on_message(m, peer),
        )

    def _on_message(self, m: Any, peer: Any) -> None:
        hdr = m._header
        mid = hdr.msgId
        if mid < 0:
            self.stats.bad_packets += 1
            return
        if self._signature is not None and not self._signature.accept(m, self.stats):
            return
        self.stats.rx_msgs += 1
        sysid = hdr.srcSystem
        v = self._vehicles.get(sysid)
        if v is None:
            if mid != M.MAVLINK_MSG_ID_HEARTBEAT or sysid == self.sysid or not self._join(m, peer):
                self.stats.unknown_sysid_msgs += 1
                return
            v = self._vehicles[sysid]
        if self._peer_of.get(sysid) != peer:
            self._peer_of[sysid] = peer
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

    def _join(self, hb: Any, peer: Any) -> bool:
        now = time.monotonic()
        sysid = hb._header.srcSystem
        self._peer_of[sysid] = (
            peer  # before the event: a subscriber may command the vehicle at once
        )
        v = self._membership.join(
            sysid=sysid,
            compid=hb._header.srcComponent,
            mav_type=hb.type,
            autopilot=hb.autopilot,
            now_s=now,
        )
        if v is None:
            del self._peer_of[sysid]
            return False
        self._request_streams(v, now)
        return True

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
