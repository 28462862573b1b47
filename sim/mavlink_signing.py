"""MAVLink 2 signing facts both ends of the link share: the signing clock and the key file rule.

The emulator (:mod:`sim.emulator.wire`) and the ground station (:mod:`mavlink_bridge.signing`,
:mod:`mavlink_bridge.cli`) use these, so the clock and the key format are written once.
"""

from __future__ import annotations

import hashlib
import time

__all__ = ["MAVLINK_EPOCH_UNIX_S", "signing_timestamp_now", "signing_key_from_bytes"]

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
