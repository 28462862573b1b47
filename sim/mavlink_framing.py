"""MAVLink frame boundaries in a whole datagram, written once for both ends of the link.

A UDP datagram holds whole frames, so both the emulator (:mod:`sim.emulator.wire`) and the
ground station (:mod:`mavlink_bridge.codec`) cut frames out of it themselves and hand each to
pymavlink's ``decode`` (CRC, unpacking), instead of feeding its byte-by-byte stream parser. They
count what they skip differently; where the frames are is decided here.
"""

from __future__ import annotations

__all__ = [
    "STX_V1",
    "STX_V2",
    "FLAG_SIGNED",
    "SIGNATURE_LEN",
    "FRAME",
    "GARBAGE",
    "SHORT_HEADER",
    "PAST_END",
    "frame_at",
]

STX_V2 = 0xFD  #: MAVLink 2 start marker
STX_V1 = 0xFE  #: MAVLink 1 start marker
FLAG_SIGNED = 0x01  #: incompat flag: a 13-byte signature follows the CRC
SIGNATURE_LEN = 13

FRAME = 0  #: a whole frame of ``length`` bytes starts here
GARBAGE = 1  #: ``length`` bytes up to the next start marker (or the end) are no frame
SHORT_HEADER = 2  #: a marker too close to the end for its header: nothing more to read
PAST_END = 3  #: a header whose frame runs past the end: resume one byte later


def frame_at(data: bytes, i: int) -> tuple[int, int, int, bool]:
    """What starts at ``data[i]``: ``(kind, length, msgid, signed)`` (``msgid`` and ``signed``
    only for :data:`FRAME` and :data:`PAST_END`). A run of garbage is found with ``bytes.find``
    (C speed), not byte by byte. After a frame that does not decode, callers resume at
    ``i + 1``: a marker byte inside garbage must not swallow a real frame behind it."""
    n = len(data)
    b = data[i]
    if b == STX_V2:
        if i + 10 > n:
            return SHORT_HEADER, n - i, -1, False
        signed = bool(data[i + 2] & FLAG_SIGNED)
        total = 12 + data[i + 1] + (SIGNATURE_LEN if signed else 0)
        msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
    elif b == STX_V1:
        if i + 6 > n:
            return SHORT_HEADER, n - i, -1, False
        signed = False
        total = 8 + data[i + 1]
        msgid = data[i + 5]
    else:
        j2 = data.find(b"\xfd", i + 1)
        j1 = data.find(b"\xfe", i + 1)
        if j2 < 0:
            j = j1 if j1 >= 0 else n
        else:
            j = j2 if j1 < 0 or j2 < j1 else j1
        return GARBAGE, j - i, -1, False
    if i + total > n:
        return PAST_END, total, msgid, signed
    return FRAME, total, msgid, signed
