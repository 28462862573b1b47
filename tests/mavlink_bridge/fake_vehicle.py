"""A minimal MAVLink vehicle for protocol tests (independent of ``sim.emulator``).

It speaks the vehicle side of the mission protocol in PX4's way (MISSION_REQUEST_INT, items
from seq 0) or ArduPilot's (legacy MISSION_REQUEST, seq 0 home, downloads with current = 0 and
NaN params as 0.0), can answer an upload with a chosen error ACK at a chosen item, stop its
heartbeats, report a battery level and a mode, and ACK commands with a chosen result.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as M

from sim.mavlink_enums import MavCmd


@dataclass
class FakeConfig:
    sysid: int = 1
    ardupilot: bool = False
    error_at: tuple[int, int] | None = None  # (seq, MAV_MISSION_RESULT) to answer once
    heartbeats: bool = True
    battery_pct: int = 90
    custom_mode: int = (4 << 16) | (3 << 24)  # PX4 AUTO.LOITER / ArduCopter: set below
    command_result: int = 0
    signing_key: bytes | None = None
    telemetry_hz: float = 5.0
    stall_at: int | None = None  # go silent once on receiving this item (the next COUNT revives it)
    mess_requests: bool = False  # duplicate every request and re-ask an earlier item now and then
    silent: bool = False  # answer nothing (heartbeats still go out)
    armed: bool = False
    received: list = field(default_factory=list)


class FakeVehicle(asyncio.DatagramProtocol):
    def __init__(self, cfg: FakeConfig, gcs: tuple[str, int]) -> None:
        self.cfg = cfg
        self.gcs = gcs
        self.mav = M.MAVLink(None, srcSystem=cfg.sysid, srcComponent=1)
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        if cfg.signing_key is not None:
            self.mav.signing.secret_key = cfg.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = int((time.time() - 1_420_070_400) * 100_000)
            self.parser.signing.secret_key = cfg.signing_key
            self.parser.signing.timestamp = self.mav.signing.timestamp
        if cfg.ardupilot and cfg.custom_mode == (4 << 16) | (3 << 24):
            cfg.custom_mode = 5  # LOITER
        self.mission: list = []
        self._up: dict | None = None
        self._done_at: float | None = None
        self.transport: asyncio.DatagramTransport | None = None
        self.tasks: list[asyncio.Task] = []
        self.commands: list[tuple[int, tuple]] = []

    # -- plumbing ---------------------------------------------------------------------------
    async def start(self) -> FakeVehicle:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: self, local_addr=("127.0.0.1", 0)
        )
        self.tasks = [loop.create_task(self._heartbeat()), loop.create_task(self._timer())]
        return self

    async def stop(self) -> None:
        for t in self.tasks:
            t.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)
        if self.transport is not None:
            self.transport.close()

    def send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if self.transport is not None:
            self.transport.sendto(bytes(buf), self.gcs)

    async def _heartbeat(self) -> None:
        k = 0
        while True:
            if self.cfg.heartbeats and k % max(int(self.cfg.telemetry_hz), 1) == 0:
                autopilot = 3 if self.cfg.ardupilot else 12
                self.send(
                    self.mav.heartbeat_encode(
                        2, autopilot, 1 | (128 if self.cfg.armed else 0), self.cfg.custom_mode, 3
                    )
                )
            self.send(
                self.mav.sys_status_encode(
                    0, 0, 0, 500, 12600, -1, self.cfg.battery_pct, 0, 0, 0, 0, 0, 0
                )
            )
            k += 1
            await asyncio.sleep(1.0 / self.cfg.telemetry_hz)

    async def _timer(self) -> None:
        while True:
            await asyncio.sleep(0.5)
            up = self._up
            if up is not None and time.monotonic() - up["t"] > 0.5:
                self._request(len(up["items"]))

    # -- protocol ---------------------------------------------------------------------------
    def datagram_received(self, data: bytes, addr) -> None:
        for m in self.parser.parse_buffer(data) or []:
            if m.get_type() == "BAD_DATA":
                continue
            self.cfg.received.append(m.get_type())
            tgt = getattr(m, "target_system", self.cfg.sysid)
            if tgt not in (0, self.cfg.sysid):
                continue
            if self.cfg.silent:
                continue
            h = getattr(self, "_on_" + m.get_type().lower(), None)
            if h is not None:
                h(m)

    def _ack(self, code: int) -> None:
        self.send(self.mav.mission_ack_encode(255, 190, code, 0))

    def _request(self, seq: int) -> None:
        seqs = [seq]
        if self.cfg.mess_requests:
            seqs = [seq, seq] + ([seq - 1] if seq >= 1 and seq % 3 == 0 else [])
        for s in seqs:
            if self.cfg.ardupilot:
                self.send(self.mav.mission_request_encode(255, 190, s, 0))
            else:
                self.send(self.mav.mission_request_int_encode(255, 190, s, 0))
        if self._up is not None:
            self._up["t"] = time.monotonic()

    def _on_mission_count(self, m) -> None:
        if m.count == 0:
            self.mission = []
            self._ack(0)
            return
        self._up = {"count": m.count, "items": [], "t": time.monotonic()}
        self._request(0)

    def _on_mission_item_int(self, m) -> None:
        if self.cfg.stall_at is not None and m.seq == self.cfg.stall_at:
            self.cfg.stall_at = None
            self._up = None  # silent: no request, no ACK, until the next MISSION_COUNT
            return
        up = self._up
        if up is None:
            if self._done_at is not None and m.seq == len(self.mission) - 1:
                self._ack(0)
            return
        if m.seq != len(up["items"]):
            self._request(len(up["items"]))
            return
        if self.cfg.error_at is not None and m.seq == self.cfg.error_at[0]:
            code = self.cfg.error_at[1]
            self.cfg.error_at = None
            self._up = None
            self._ack(code)
            return
        up["items"].append(m)
        if len(up["items"]) < up["count"]:
            self._request(len(up["items"]))
            return
        self.mission = up["items"]
        self._up = None
        self._done_at = time.monotonic()
        self._ack(0)

    def _on_mission_request_list(self, m) -> None:
        self.send(self.mav.mission_count_encode(255, 190, len(self.mission), 0))

    def _on_mission_request_int(self, m) -> None:
        if not 0 <= m.seq < len(self.mission):
            self._ack(13)
            return
        it = self.mission[m.seq]
        p = [it.param1, it.param2, it.param3, it.param4]
        cur = it.current
        if self.cfg.ardupilot:  # ArduPilot: NaN params come back as 0.0, current 0
            p = [0.0 if math.isnan(x) else x for x in p]
            cur = 0
        self.send(
            self.mav.mission_item_int_encode(
                255,
                190,
                it.seq,
                it.frame,
                it.command,
                cur,
                it.autocontinue,
                *p,
                it.x,
                it.y,
                it.z,
                0,
            )
        )

    def _on_mission_clear_all(self, m) -> None:
        self.mission = []
        self._ack(0)

    def _on_command_long(self, m) -> None:
        self.commands.append((m.command, (m.param1, m.param2, m.param3)))
        if m.command == MavCmd.COMPONENT_ARM_DISARM and self.cfg.command_result == 0:
            self.cfg.armed = m.param1 == 1.0
        if m.command == MavCmd.DO_SET_MODE:
            self.cfg.custom_mode = (
                int(m.param2)
                if self.cfg.ardupilot
                else (int(m.param2) << 16) | (int(m.param3) << 24)
            )
        self.send(self.mav.command_ack_encode(m.command, self.cfg.command_result, 0, 0, 255, 190))


async def start_fake(cfg: FakeConfig, gcs_port: int) -> FakeVehicle:
    return await FakeVehicle(cfg, ("127.0.0.1", gcs_port)).start()
