"""The signing clock and the key-file rule, written once for both ends of the link."""

from __future__ import annotations

import hashlib

import pytest

from mavlink_bridge import signing as bridge_signing
from sim.emulator import wire
from sim.mavlink_signing import signing_key_from_bytes, signing_timestamp_now


def test_one_clock_and_one_key_rule_for_both_ends():
    assert wire.signing_timestamp_now is signing_timestamp_now
    assert bridge_signing.signing_timestamp_now is signing_timestamp_now
    assert signing_timestamp_now() > 0


def test_key_file_forms():
    key = bytes(range(32))
    assert signing_key_from_bytes(key.hex().encode() + b"\n") == key  # 64 hex digits
    assert signing_key_from_bytes(key) == key  # 32 raw bytes
    assert (
        signing_key_from_bytes(b"  swarm passphrase\n")
        == hashlib.sha256(b"swarm passphrase").digest()
    )
    with pytest.raises(ValueError, match="empty"):
        signing_key_from_bytes(b" \n")


def test_both_loaders_read_a_file_the_same(tmp_path):
    from mavlink_bridge.cli import _signing

    f = tmp_path / "key"
    f.write_text("correct horse battery staple\n")
    emulator_key = wire.load_signing_key(f)

    class Args:
        signing_key = str(f)

    assert _signing(Args()).key == emulator_key  # type: ignore[arg-type]
