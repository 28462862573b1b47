"""Framing and signature checks of the ground station's link, with no sockets.

:func:`split_datagram` cuts the MAVLink frames out of one UDP datagram and decodes each with
pymavlink; :class:`SignatureCheck` accepts or drops a decoded MAVLink 2 message by its signature
(authenticity, then replay). :class:`LinkStats` counts what was dropped and why. The ground
station (:mod:`mavlink_bridge.link`) wires them to its transport.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.signing import SigningConfig

__all__ = ["LinkStats", "split_datagram", "SignatureCheck"]

M = mavlink
_STX_V2 = 0xFD
_STX_V1 = 0xFE
_FLAG_SIGNED = 0x01
_SIGNATURE_LEN = 13
#: a first message of a stream may be this far behind our clock (10 us units: one minute)
_REPLAY_WINDOW = 6_000_000


@dataclass
class LinkStats:
    """Counters of the whole link."""

    rx_bytes: int = 0
    rx_msgs: int = 0
    tx_msgs: int = 0
    bad_packets: int = 0  # garbage, truncated, bad CRC (pymavlink BAD_DATA)
    unsigned_dropped: int = 0
    forged_dropped: int = 0
    replayed_dropped: int = 0
    unknown_sysid_msgs: int = 0

    def to_json(self) -> dict[str, int]:
        return dict(self.__dict__)


def split_datagram(
    data: bytes,
    *,
    decode: Callable[[bytearray], Any],
    stats: LinkStats,
    on_message: Callable[[Any], None],
) -> None:
    """Cut every frame out of one datagram and hand each decoded message to ``on_message``.

    A datagram holds whole frames, so they are cut out here and handed to pymavlink's
    ``decode`` (CRC, unpacking) directly: pymavlink's byte-by-byte stream parser is not needed,
    and a truncated frame cannot spill into the next datagram. Garbage, truncated frames and bad
    CRCs are counted in ``stats.bad_packets`` and skipped.

    :param decode: ``MAVLink.decode`` of a decoder used for nothing else.
    """
    n = len(data)
    i = 0
    while i < n:
        b = data[i]
        if b == _STX_V2:
            if i + 10 > n:
                stats.bad_packets += 1
                return
            total = 12 + data[i + 1] + (_SIGNATURE_LEN if data[i + 2] & _FLAG_SIGNED else 0)
        elif b == _STX_V1:
            if i + 6 > n:
                stats.bad_packets += 1
                return
            total = 8 + data[i + 1]
        else:
            j = i + 1
            while j < n and data[j] != _STX_V2 and data[j] != _STX_V1:
                j += 1
            stats.bad_packets += 1
            i = j
            continue
        if i + total > n:
            stats.bad_packets += 1
            i += 1
            continue
        try:
            m = decode(bytearray(data) if total == n else bytearray(data[i : i + total]))
        except M.MAVError:
            stats.bad_packets += 1
            i += 1
            continue
        i += total
        on_message(m)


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
        if buf[0] != _STX_V2 or not buf[2] & _FLAG_SIGNED:
            if self.signing.allow_unsigned:
                return True
            stats.unsigned_dropped += 1
            return False
        digest = hashlib.sha256(self.signing.key + bytes(buf[:-6])).digest()[:6]
        if digest != bytes(buf[-6:]):
            stats.forged_dropped += 1
            return False
        stamp = int.from_bytes(buf[-12:-6], "little")
        hdr = m._header
        key = (buf[-_SIGNATURE_LEN], hdr.srcSystem, hdr.srcComponent)
        last = self.streams.get(key)
        now = self._clock()
        if (last is not None and stamp <= last) or (last is None and stamp + _REPLAY_WINDOW < now):
            stats.replayed_dropped += 1
            return False
        self.streams[key] = stamp
        if stamp > now:
            self._advance(stamp)
        return True
