"""A minimal raw ground station for tests and demos of the emulator (loopback UDP).

:class:`RawGcs` encodes with pymavlink and decodes replies on one UDP socket; every receive has
a timeout and every retry a bound. It is deliberately independent of ``mavlink_bridge`` so the
emulator's tests do not test the bridge against itself.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.types import LinkCounters
from sim.emulator.wire import parse_datagram
from sim.geo import DEFAULT_ORIGIN
from sim.mavlink_enums import Autopilot, MavCmd, MavFrame, MissionResult

__all__ = ["RawGcs", "waypoints", "HOME"]

M = mavlink
#: the default origin of the tests' swarms
HOME = (DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg)  # every command's default origin
#: replies kept while waiting for something else (telemetry is dropped, it comes again)
_KEEP = frozenset(
    {
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
        "COMMAND_ACK",
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_ITEM_REACHED",
        "STATUSTEXT",
        "AUTOPILOT_VERSION",
        "PARAM_VALUE",
    }
)


class RawGcs:
    """A minimal ground station on one UDP socket: encode with pymavlink, decode replies.

    Every receive has a timeout. ``peer`` is where :meth:`send` writes (one vehicle's port);
    vehicles answer to the socket's address, and also stream to it as the swarm's GCS port.
    """

    def __init__(self, sysid: int = 255, compid: int = 190) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.peers: dict[int, tuple[str, int]] = {}
        self.pending: list[mavlink.MAVLink_message] = []
        #: what the ground station's own parser skipped (garbage, truncated frames, bad CRCs)
        self.counters = LinkCounters()

    def close(self) -> None:
        self.sock.close()

    def encode(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return buf

    def send(self, sysid: int, msg: mavlink.MAVLink_message) -> bytes:
        buf = self.encode(msg)
        self.send_raw(sysid, buf)
        return buf

    def send_raw(self, sysid: int, data: bytes) -> None:
        self.sock.sendto(data, self.peers[sysid])

    def _pump(self, timeout_s: float) -> None:
        self.sock.settimeout(max(0.001, timeout_s))
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return
        # one datagram at a time, like the vehicles: a truncated frame cannot eat the next one
        for msg in parse_datagram(data, decoder=self.parser, counters=self.counters, signing=None):
            self.peers.setdefault(msg.get_srcSystem(), addr)
            self.pending.append(msg)

    def recv(
        self,
        mtype: str | tuple[str, ...],
        *,
        sysid: int | None = None,
        timeout_s: float = 3.0,
        cond: Callable[[mavlink.MAVLink_message], bool] | None = None,
    ) -> mavlink.MAVLink_message | None:
        types = (mtype,) if isinstance(mtype, str) else mtype
        deadline = time.monotonic() + timeout_s
        while True:
            for i, msg in enumerate(self.pending):
                if msg.get_type() in types and (sysid is None or msg.get_srcSystem() == sysid):
                    if cond is None or cond(msg):
                        del self.pending[i]
                        return msg
            self.pending = [m for m in self.pending if m.get_type() in _KEEP][-500:]
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._pump(min(left, 0.1))

    def drain(self, duration_s: float = 0.05) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self._pump(end - time.monotonic())
        self.pending.clear()

    def discover(self, sysids: list[int], timeout_s: float = 3.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not set(sysids) <= set(self.peers) and time.monotonic() < deadline:
            self._pump(0.05)
        missing = set(sysids) - set(self.peers)
        assert not missing, f"no heartbeat from {missing}"

    def heartbeat(self, sysid: int) -> None:
        self.send(
            sysid,
            self.mav.heartbeat_encode(M.MAV_TYPE_GCS, Autopilot.INVALID, 0, 0, M.MAV_STATE_ACTIVE),
        )

    def command(
        self, sysid: int, command: int, *params: float, timeout_s: float = 3.0
    ) -> int | None:
        """COMMAND_LONG and its result (None: no COMMAND_ACK). A MISSION_START that PX4 refuses
        while it checks a mission just uploaded is retried for ``MISSION_CHECK_WAIT_S``, as the
        ground station does (:meth:`mavlink_bridge.commands.Commander.start_mission`)."""
        p = list(params) + [0.0] * (7 - len(params))
        retry_until = time.monotonic() + (
            self.MISSION_CHECK_WAIT_S if command == M.MAV_CMD_MISSION_START else 0.0
        )
        while True:
            self.send(sysid, self.mav.command_long_encode(sysid, 1, command, 0, *p))
            ack = self.recv(
                "COMMAND_ACK", sysid=sysid, timeout_s=timeout_s, cond=lambda m: m.command == command
            )
            if ack is None or ack.result != M.MAV_RESULT_DENIED or time.monotonic() > retry_until:
                return None if ack is None else ack.result
            time.sleep(0.1)

    #: how long :meth:`command` retries a refused MISSION_START (s)
    MISSION_CHECK_WAIT_S = 1.0

    # -- mission helpers (with bounded retries, like a real ground station) --------------
    def upload(
        self,
        sysid: int,
        items: list[dict],
        *,
        timeout_s: float = 5.0,
        mission_type: int = 0,
        reply_int: bool | None = None,
    ) -> int | None:
        """Upload; returns the final MISSION_ACK type (None on timeout). ``reply_int``: answer
        with MISSION_ITEM_INT (True), legacy MISSION_ITEM (False) or as asked (None)."""
        self.send(sysid, self.mav.mission_count_encode(sysid, 1, len(items), mission_type))
        deadline = time.monotonic() + timeout_s
        last_count = time.monotonic()
        got_request = False
        while time.monotonic() < deadline:
            msg = self.recv(
                ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                sysid=sysid,
                timeout_s=0.3,
            )
            if msg is None:
                if not got_request and time.monotonic() - last_count > 0.3:
                    self.send(
                        sysid, self.mav.mission_count_encode(sysid, 1, len(items), mission_type)
                    )
                    last_count = time.monotonic()
                continue
            if msg.get_type() == "MISSION_ACK":
                return msg.type
            got_request = True
            it = items[msg.seq]
            as_int = msg.get_type() == "MISSION_REQUEST_INT" if reply_int is None else reply_int
            if as_int:
                self.send(
                    sysid,
                    self.mav.mission_item_int_encode(
                        sysid, 1, msg.seq, **it, mission_type=mission_type
                    ),
                )
            else:
                f = dict(it)
                f["x"], f["y"] = it["x"] / 1e7, it["y"] / 1e7
                self.send(
                    sysid,
                    self.mav.mission_item_encode(sysid, 1, msg.seq, **f, mission_type=mission_type),
                )
        return None

    def download(
        self, sysid: int, *, timeout_s: float = 5.0, legacy: bool = False, final_ack: bool = True
    ) -> list | None:
        deadline = time.monotonic() + timeout_s
        count_msg = None
        while count_msg is None and time.monotonic() < deadline:
            self.send(sysid, self.mav.mission_request_list_encode(sysid, 1, 0))
            count_msg = self.recv("MISSION_COUNT", sysid=sysid, timeout_s=0.3)
        if count_msg is None:
            return None
        out = []
        want = "MISSION_ITEM" if legacy else "MISSION_ITEM_INT"
        for seq in range(count_msg.count):
            item = None
            while item is None and time.monotonic() < deadline:
                enc = (
                    self.mav.mission_request_encode
                    if legacy
                    else self.mav.mission_request_int_encode
                )
                self.send(sysid, enc(sysid, 1, seq, 0))
                item = self.recv(want, sysid=sysid, timeout_s=0.3, cond=_seq_is(seq))
            if item is None:
                return None
            out.append(item)
        if final_ack:
            self.send(sysid, self.mav.mission_ack_encode(sysid, 1, MissionResult.ACCEPTED, 0))
        return out


def waypoints(
    n: int, *, hold_s: float = 0.0, alt_m: float = 30.0, spacing_deg: float = 0.0004
) -> list[dict]:
    """``n`` NAV_WAYPOINT items in a zig-zag over the area (MISSION_ITEM_INT fields)."""
    items = []
    for i in range(n):
        lat = HOME[0] + 0.0002 + spacing_deg * (i // 5)
        lon = HOME[1] + 0.0002 + spacing_deg * (i % 5 if (i // 5) % 2 == 0 else 4 - i % 5)
        items.append(
            dict(
                frame=MavFrame.GLOBAL_RELATIVE_ALT_INT,
                command=MavCmd.NAV_WAYPOINT,
                current=int(i == 0),
                autocontinue=1,
                param1=hold_s,
                param2=2.0,
                param3=0.0,
                param4=math.nan,
                x=int(round(lat * 1e7)),
                y=int(round(lon * 1e7)),
                z=alt_m,
            )
        )
    return items


def _seq_is(seq: int) -> Callable[[mavlink.MAVLink_message], bool]:
    """A ``recv`` condition: the message is about mission item ``seq``."""
    return lambda m: bool(m.seq == seq)
