"""Frame boundaries in a datagram, written once (sim.mavlink_framing) for the emulator's wire
and the ground station's codec."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as M

from sim import mavlink_framing as fr


def _frames() -> tuple[bytes, bytes]:
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    mav.signing.timestamp = 1
    signed = M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
    return bytes(hb), bytes(signed)


def test_kinds_and_lengths():
    hb, signed = _frames()
    assert fr.frame_at(hb, 0) == (fr.FRAME, len(hb), 0, False)
    assert fr.frame_at(signed, 0) == (fr.FRAME, len(signed), 0, True)
    assert len(signed) == len(hb) + fr.SIGNATURE_LEN
    data = b"\x00\x01\x02" + hb + signed
    assert fr.frame_at(data, 0) == (fr.GARBAGE, 3, -1, False)  # up to the next marker
    assert fr.frame_at(data, 3)[0] == fr.FRAME and fr.frame_at(data, 3 + len(hb))[0] == fr.FRAME
    assert fr.frame_at(b"\x07" * 5, 0) == (fr.GARBAGE, 5, -1, False)  # no marker: to the end
    assert fr.frame_at(hb[:5], 0)[0] == fr.SHORT_HEADER
    assert fr.frame_at(hb[:-1], 0)[:2] == (fr.PAST_END, len(hb))


def test_both_ends_count_one_datagram_alike():
    # the emulator and the ground station find the same frames in one hostile datagram
    from mavlink_bridge.codec import LinkStats, split_datagram
    from sim.emulator.types import LinkCounters
    from sim.emulator.wire import parse_datagram

    hb, _ = _frames()
    data = b"junk" + hb + b"\xfd\x09" + hb + hb[:-3]
    got: list[object] = []
    stats = LinkStats()
    bad = split_datagram(data, decode=M.MAVLink(None).decode, stats=stats, on_message=got.append)
    counters = LinkCounters()
    emu = parse_datagram(data, decoder=M.MAVLink(None), counters=counters, signing=None)
    assert len(got) == len(emu) == 2
    # the leading junk and the false header are skipped, the cut-off frame at the end is counted
    assert bad >= 2 and counters.garbage_bytes >= 4 and counters.truncated_frames >= 1
