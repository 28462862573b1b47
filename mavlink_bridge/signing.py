"""MAVLink 2 signing: the key, the link id and the timestamp that must never go backwards.

Signing gives authenticity and replay protection, not secrecy. With a :class:`SigningConfig`
the ground station signs everything it sends and drops every received packet whose signature is
bad, whose timestamp is not newer than the last one of the same (link id, sysid, compid)
stream, or whose new stream starts more than a minute behind our clock (pymavlink's checks,
with one :class:`pymavlink` signing state shared by all peers so that a packet replayed from a
new address is still caught). Dropped packets are counted in the link statistics.

The outgoing timestamp (10 us units since 2015-01-01 UTC) is kept at least the wall clock and
persisted to ``timestamp_path`` on close, so a restart never reuses a timestamp. The key is
never logged: ``repr`` shows only a fingerprint.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field
from pathlib import Path

from mavlink_bridge.errors import ConfigError
from sim.mavlink_signing import MAVLINK_EPOCH_UNIX_S, signing_timestamp_now

__all__ = ["SigningConfig", "signing_timestamp_now", "MAVLINK_EPOCH_UNIX_S"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SigningConfig:
    """A 32-byte secret key and how to use it.

    :param key: the 32-byte secret (build with :meth:`from_hex` or :meth:`from_passphrase`).
    :param link_id: our link id in the signature trailer (0-255).
    :param allow_unsigned: accept unsigned packets too (counted); default: drop them.
    :param timestamp_path: file that keeps the last outgoing timestamp across restarts.
    """

    key: bytes = field(repr=False)
    link_id: int = 0
    allow_unsigned: bool = False
    timestamp_path: Path | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != 32:
            raise ConfigError(
                "signing key: must be 32 bytes; give 64 hex digits or a passphrase (hashed with SHA-256)"
            )
        if not 0 <= self.link_id <= 255:
            raise ConfigError(f"signing link_id: {self.link_id} is outside 0..255")

    def __repr__(self) -> str:
        return (
            f"SigningConfig(key=<sha256 {self.fingerprint}>, link_id={self.link_id}, "
            f"allow_unsigned={self.allow_unsigned}, timestamp_path={self.timestamp_path!r})"
        )

    @property
    def fingerprint(self) -> str:
        """First 8 hex digits of SHA-256(key): tells keys apart without revealing them."""
        return hashlib.sha256(bytes(self.key)).hexdigest()[:8]

    @classmethod
    def from_hex(cls, text: str, **kwargs) -> SigningConfig:
        try:
            key = bytes.fromhex(text.strip())
        except ValueError:
            raise ConfigError(
                "signing key: not hexadecimal; give 64 hex digits (32 bytes)"
            ) from None
        return cls(key=key, **kwargs)

    @classmethod
    def from_passphrase(cls, passphrase: str, **kwargs) -> SigningConfig:
        """SHA-256 of the passphrase, as MAVProxy's ``signing setup`` and QGroundControl do."""
        if not passphrase:
            raise ConfigError("signing passphrase: empty; give a non-empty passphrase")
        return cls(key=hashlib.sha256(passphrase.encode("utf-8")).digest(), **kwargs)

    def initial_timestamp(self) -> int:
        """max(now, persisted + 1)."""
        ts = signing_timestamp_now()
        if self.timestamp_path is not None and self.timestamp_path.exists():
            try:
                ts = max(ts, int(self.timestamp_path.read_text().strip()) + 1)
            except (OSError, ValueError) as err:
                log.warning(
                    "signing timestamp file %s unreadable (%s); using the clock",
                    self.timestamp_path,
                    err,
                )
        return ts

    def persist_timestamp(self, timestamp: int) -> None:
        if self.timestamp_path is None:
            return
        try:
            self.timestamp_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.timestamp_path.with_suffix(".tmp")
            tmp.write_text(str(int(timestamp)))
            tmp.replace(self.timestamp_path)
        except OSError as err:
            log.warning(
                "could not persist the signing timestamp to %s: %s", self.timestamp_path, err
            )
