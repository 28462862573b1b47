"""Framing and signature checks of the ground station's link, with no sockets.

:func:`split_datagram` cuts the MAVLink frames out of one UDP datagram and decodes each with
pymavlink; :class:`SignatureCheck` accepts or drops a decoded MAVLink 2 message by its signature
(authenticity, then replay). :class:`LinkStats` counts what was dropped and why. The ground
station (:mod:`mavlink_bridge.link`) wires them to its transport.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.signing import SigningConfig
from sim.mavlink_framing import (
    FLAG_SIGNED,
    GARBAGE,
    PAST_END,
    SHORT_HEADER,
    STX_V2,
    frame_at,
)
from sim.mavlink_signing import is_replay, signature_is_authentic, signature_stamp

__all__ = ["LinkStats", "VehicleLinkCounters", "split_datagram", "SignatureCheck"]

M = mavlink


@dataclass
class LinkStats:
    """Counters of the whole link (every field a count since the link opened)."""

    rx_bytes: int = 0
    rx_datagrams: int = 0  #: datagrams (UDP) or reads (TCP, serial) received
    rx_msgs: int = 0  #: messages accepted (signature good, from an admitted vehicle)
    tx_msgs: int = 0
    bad_packets: int = 0  #: garbage, truncated, bad CRC (pymavlink BAD_DATA)
    unsigned_dropped: int = 0
    forged_dropped: int = 0
    replayed_dropped: int = 0
    #: messages of a system id not (yet) in the swarm, dropped: not a heartbeat, not on the
    #: allow-list, not a vehicle, or our own id
    unknown_sysid_msgs: int = 0
    #: messages of an admitted vehicle's system id from an address it is not pinned to, dropped
    foreign_address_msgs: int = 0
    #: datagrams from an address no admitted vehicle is pinned to
    stranger_datagrams: int = 0
    #: frames in a stranger's datagram skipped unread (only a HEARTBEAT can admit a stranger)
    stranger_frames_skipped: int = 0
    #: datagrams the kernel dropped because the receive buffer was full (Linux SO_RXQ_OVFL)
    kernel_dropped: int = 0
    #: the latest the link's heartbeat watch ran behind its schedule (ms): the link loop's lag
    watch_lag_max_ms: int = 0

    @property
    def bad_signatures(self) -> int:
        return self.unsigned_dropped + self.forged_dropped + self.replayed_dropped

    def to_json(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class VehicleLinkCounters:
    """Drop counters of one admitted vehicle (with its ``msgs`` and ``lost_msgs``, what
    ``/metrics`` and ``/health`` show of it).

    :param datagrams: datagrams (or stream reads) from its pinned address.
    :param parse_errors: bad frames (garbage, truncated, bad CRC) in datagrams from its address.
    :param bad_signatures: messages with its system id dropped as unsigned, forged or replayed.
    :param dropped: messages with its system id dropped for coming from another address.
    """

    datagrams: int = 0
    parse_errors: int = 0
    bad_signatures: int = 0
    dropped: int = 0

    def to_json(self) -> dict[str, int]:
        return dict(self.__dict__)


def split_datagram(
    data: bytes,
    *,
    decode: Callable[[bytearray], Any],
    stats: LinkStats,
    on_message: Callable[[Any], None],
    only_msgid: int | None = None,
) -> int:
    """Cut every frame out of one datagram and hand each decoded message to ``on_message``;
    returns the number of bad frames (also added to ``stats.bad_packets``).

    A datagram holds whole frames, so they are cut out here and handed to pymavlink's
    ``decode`` (CRC, unpacking) directly: pymavlink's byte-by-byte stream parser is not needed,
    and a truncated frame cannot spill into the next datagram. Garbage, truncated frames and bad
    CRCs are counted in ``stats.bad_packets`` and skipped; a run of garbage is skipped with
    ``bytes.find`` (C speed), not byte by byte.

    :param decode: ``MAVLink.decode`` of a decoder used for nothing else.
    :param only_msgid: decode only frames with this message id (the header says it before any
        CRC is computed); others are counted in ``stats.stranger_frames_skipped``. A stranger's
        datagram is read so: nothing but a HEARTBEAT can admit it, and a flood of it costs a
        header peek per frame, not a CRC.
    """
    n = len(data)
    i = 0
    bad = 0
    while i < n:
        kind, total, msgid, _ = frame_at(data, i)
        if kind == GARBAGE:
            bad += 1
            i += total
            continue
        if kind == SHORT_HEADER:
            bad += 1
            break
        if kind == PAST_END:
            bad += 1
            i += 1
            continue
        if only_msgid is not None and msgid != only_msgid:
            # not decoded, so it may be garbage that only looks like a header: go on one byte
            # later (the next marker is found with bytes.find), never miss a frame behind it
            stats.stranger_frames_skipped += 1
            i += 1
            continue
        try:
            m = decode(bytearray(data) if total == n else bytearray(data[i : i + total]))
        except M.MAVError:
            bad += 1
            i += 1
            continue
        i += total
        on_message(m)
    stats.bad_packets += bad
    return bad


class SignatureCheck:
    """MAVLink 2 signature checks of received messages (see /work/shared/MAVLINK.md, signing).

    Drops unsigned messages (unless the config allows them), forged ones (bad 48-bit SHA-256
    digest), and replays: a timestamp not newer than the last of the same (link id, sysid,
    compid) stream, or a new stream's first message more than a minute behind our clock.

    :param signing: key and policy.
    :param clock: ``clock()`` returns our signing clock (10 us units since 2015);
        ``advance(stamp)`` moves it forward to a newer stamp seen on the link.
    """

    def __init__(
        self, signing: SigningConfig, *, clock: Callable[[], int], advance: Callable[[int], None]
    ) -> None:
        self.signing = signing
        self._clock = clock
        self._advance = advance
        self.streams: dict[tuple[int, int, int], int] = {}

    def accept(self, m: Any, stats: LinkStats) -> bool:
        """Whether ``m`` may be acted on; a dropped message is counted in ``stats``."""
        buf = m._msgbuf
        if buf[0] != STX_V2 or not buf[2] & FLAG_SIGNED:
            if self.signing.allow_unsigned:
                return True
            stats.unsigned_dropped += 1
            return False
        if not signature_is_authentic(self.signing.key, buf):
            stats.forged_dropped += 1
            return False
        link_id, stamp = signature_stamp(buf)
        hdr = m._header
        key = (link_id, hdr.srcSystem, hdr.srcComponent)
        now = self._clock()
        if is_replay(self.streams.get(key), stamp, now):
            stats.replayed_dropped += 1
            return False
        self.streams[key] = stamp
        if stamp > now:
            self._advance(stamp)
        return True
