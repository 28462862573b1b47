"""MAVLink framing and signature checks on whole UDP datagrams.

pymavlink's own parser folds every signing failure into one "Invalid signature" error and
counts bad CRCs only in a total, so the emulator frames datagrams itself: it splits a datagram
into frames, counts garbage bytes, truncated frames, bad CRCs and unknown ids, and classifies a
signing failure as *unsigned*, *forged* (signature does not match the key) or *replayed*
(timestamp not newer than the stream's last, or a new stream more than a minute behind). The
checks follow ``MAVLink.check_signature`` in pymavlink, with one change: a stream's timestamp
is only advanced by a packet whose signature is good, so a forged packet cannot poison it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.types import LinkCounters, SigningKeyError
from sim.mavlink_framing import GARBAGE, PAST_END, SHORT_HEADER, frame_at
from sim.mavlink_signing import (
    is_replay,
    signature_is_authentic,
    signature_stamp,
    signing_key_from_bytes,
    signing_timestamp_now,
)

__all__ = [
    "FrameVerdict",
    "SigningState",
    "parse_datagram",
    "signing_timestamp_now",
    "load_signing_key",
]


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte signing key from a file.

    The file holds either 64 hex digits, 32 raw bytes, or a passphrase whose SHA-256 is the key
    (MAVProxy's ``signing setup PASSPHRASE`` convention). The key is never logged.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise SigningKeyError(
            f"--signing-key: cannot read {p}: {err.strerror}; give a key file"
        ) from None
    try:
        return signing_key_from_bytes(raw)
    except ValueError:
        raise SigningKeyError(
            f"--signing-key: {p} is empty; write 64 hex digits or a passphrase"
        ) from None


class FrameVerdict(Enum):
    OK = "ok"
    UNSIGNED = "unsigned"
    FORGED = "forged"
    REPLAYED = "replayed"


@dataclass
class SigningState:
    """Incoming-signature checker of one vehicle (one link)."""

    key: bytes
    #: the newest timestamp seen or sent, 10 us units
    timestamp: int = field(default_factory=signing_timestamp_now)
    streams: dict[tuple[int, int, int], int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise SigningKeyError(
                f"signing_key: {len(self.key)} bytes; a MAVLink 2 key is 32 bytes"
            )

    def check(
        self, frame: bytes | bytearray, *, signed: bool, sysid: int, compid: int
    ) -> FrameVerdict:
        if not signed:
            return FrameVerdict.UNSIGNED
        link_id, stamp = signature_stamp(frame)
        if not signature_is_authentic(self.key, frame):
            return FrameVerdict.FORGED
        key = (link_id, sysid, compid)
        if is_replay(self.streams.get(key), stamp, self.timestamp):
            return FrameVerdict.REPLAYED
        self.streams[key] = stamp
        self.timestamp = max(self.timestamp, stamp)
        return FrameVerdict.OK


def parse_datagram(
    data: bytes,
    *,
    decoder: mavlink.MAVLink,
    counters: LinkCounters,
    signing: SigningState | None,
) -> list[mavlink.MAVLink_message]:
    """Every good message in one datagram, in order; everything else counted and skipped.

    Bytes before a start marker count as garbage; a frame whose declared length runs past the
    end of the datagram counts as truncated; a frame with a bad CRC counts as such. After a
    truncated or bad frame the scan resumes one byte after its marker, so a marker byte inside
    garbage cannot swallow a real frame behind it. With ``signing``, unsigned, forged and
    replayed frames are dropped and counted.
    """
    out: list[mavlink.MAVLink_message] = []
    i = 0
    n = len(data)
    while i < n:
        kind, total, _, signed = frame_at(data, i)
        if kind == GARBAGE:
            counters.garbage_bytes += total
            i += total
            continue
        if kind == SHORT_HEADER:
            counters.truncated_frames += 1
            break
        if kind == PAST_END:
            counters.truncated_frames += 1
            i += 1
            continue
        frame = bytearray(data[i : i + total])
        try:
            msg = decoder.decode(frame)
        except mavlink.MAVError as err:
            if "CRC" in str(err):
                counters.bad_crc += 1
            else:
                counters.truncated_frames += 1
            i += 1
            continue
        i += total
        if isinstance(msg, mavlink.MAVLink_unknown):
            counters.unknown_msgid += 1
            continue
        if signing is not None:
            verdict = signing.check(
                frame, signed=signed, sysid=msg.get_srcSystem(), compid=msg.get_srcComponent()
            )
            if verdict is not FrameVerdict.OK:
                if verdict is FrameVerdict.UNSIGNED:
                    counters.unsigned += 1
                elif verdict is FrameVerdict.FORGED:
                    counters.forged += 1
                else:
                    counters.replayed += 1
                continue
        out.append(msg)
    return out
