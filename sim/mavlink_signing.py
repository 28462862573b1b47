"""MAVLink 2 signing facts both ends of the link share: the signing clock, the key file rule,
and the signature and replay checks.

The emulator (:mod:`sim.emulator.wire`) and the ground station (:mod:`mavlink_bridge.signing`,
:mod:`mavlink_bridge.cli`) use these, so the clock and the key format are written once.
"""

from __future__ import annotations

import hashlib
import time

__all__ = [
    "MAVLINK_EPOCH_UNIX_S",
    "REPLAY_WINDOW_10US",
    "signing_timestamp_now",
    "signing_key_from_bytes",
    "signature_is_authentic",
    "signature_stamp",
    "is_replay",
]

MAVLINK_EPOCH_UNIX_S = 1_420_070_400  #: 2015-01-01T00:00:00Z, the signing clock's zero


def signing_timestamp_now() -> int:
    """MAVLink 2 signing timestamp for now: 10 us units since 2015-01-01 UTC (0 before it)."""
    return int((max(time.time(), MAVLINK_EPOCH_UNIX_S) - MAVLINK_EPOCH_UNIX_S) * 100_000)


def signing_key_from_bytes(raw: bytes) -> bytes:
    """The 32-byte key a key file holds: 64 hex digits, 32 raw bytes, or a passphrase whose
    SHA-256 is the key (MAVProxy's ``signing setup PASSPHRASE`` and QGroundControl's rule).

    :raises ValueError: the file is empty (the caller names its flag and the fix)."""
    text = raw.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(raw) == 32:
        return bytes(raw)
    if not text:
        raise ValueError("the key file is empty; write 64 hex digits or a passphrase")
    return hashlib.sha256(text).digest()


#: a new stream's first message may be this far behind our signing clock (10 us units: 1 min)
REPLAY_WINDOW_10US = 6_000_000


def signature_is_authentic(key: bytes, frame: bytes | bytearray) -> bool:
    """Whether a signed MAVLink 2 frame's 48-bit signature is SHA-256(key + frame up to the
    signature's last 6 bytes), i.e. it was made with ``key``."""
    return hashlib.sha256(bytes(key) + bytes(frame[:-6])).digest()[:6] == bytes(frame[-6:])


def signature_stamp(frame: bytes | bytearray) -> tuple[int, int]:
    """``(link_id, timestamp)`` of a signed MAVLink 2 frame (its 13-byte trailer)."""
    return frame[-13], int.from_bytes(frame[-12:-6], "little")


def is_replay(last_stamp: int | None, stamp: int, now: int) -> bool:
    """The replay rule of one (link id, sysid, compid) stream: a timestamp not newer than the
    stream's last, or a new stream's first one more than :data:`REPLAY_WINDOW_10US` behind
    ``now`` (our signing clock)."""
    if last_stamp is not None:
        return stamp <= last_stamp
    return stamp + REPLAY_WINDOW_10US < now
