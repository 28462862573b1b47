"""MAVLink in and out of one emulated vehicle: encoding, signing, peers, link faults, dispatch of
the messages it understands, and the COMMAND_ACK of every command (:mod:`sim.emulator.commands`
holds the command handlers)."""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.commands import COMMANDS
from sim.emulator.fleet_arrays import Addr
from sim.emulator.vehicle_core import VehicleCore
from sim.emulator.wire import parse_datagram, signing_timestamp_now
from sim.mavlink_enums import Autopilot, CommandResult

log = logging.getLogger(__name__)
M = mavlink

#: at most this many addresses hear the vehicle besides its ground station
MAX_PEERS = 8


class VehicleIO(VehicleCore):
    """The vehicle's link (a part of :class:`~sim.emulator.vehicle.Vehicle`).

    Uses the vehicle's ``enc``/``dec`` (pymavlink encoder and decoder), ``signing``, ``peers``,
    ``gcs_addr``, ``sendto``, ``link`` (:class:`~sim.emulator.faults.LinkImpairment`),
    ``counters``, ``sysid`` and ``fw``; its message handlers call the flight parts.
    """

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Encode once and send to the GCS address and every peer heard from."""
        if self.signing is not None:
            self.enc.signing.timestamp = max(self.enc.signing.timestamp, signing_timestamp_now())
        buf = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) & 0xFF
        self.counters.tx_packets += 1
        now = self.now_wall_s
        if self.gcs_addr is not None:
            self._down(buf, self.gcs_addr, now)
        for addr in self.peers:
            if addr != self.gcs_addr:
                self._down(buf, addr, now)

    def _down(self, buf: bytes, addr: Addr, now: float) -> None:
        if not self.link.downlink((buf, addr), now, self.sendto):
            self.counters.fault_dropped_tx += 1

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self.send(self.enc.statustext_encode(severity, text.encode("ascii", "replace")[:50]))

    def datagram(self, data: bytes, addr: Addr, wall_s: float) -> None:
        """A datagram arrived on the vehicle's port (before link faults)."""
        self.now_wall_s = wall_s
        if not self.on_link:
            return
        if not self.link.uplink((data, addr, wall_s), wall_s, self.receive):
            self.counters.fault_dropped_rx += 1

    def receive(self, data: bytes, addr: Addr, wall_s: float) -> None:
        c = self.counters
        c.rx_datagrams += 1
        msgs = parse_datagram(data, decoder=self.dec, counters=c, signing=self.signing)
        if not msgs:
            return
        if addr not in self.peers and len(self.peers) >= MAX_PEERS:
            oldest = min(self.peers, key=self.peers.__getitem__)
            del self.peers[oldest]
        self.peers[addr] = wall_s
        for msg in msgs:
            ts = getattr(msg, "target_system", 0)
            if ts not in (0, self.sysid):
                c.not_for_us += 1
                continue
            tc = getattr(msg, "target_component", 0)
            if tc not in (0, M.MAV_COMP_ID_AUTOPILOT1):
                c.not_for_us += 1
                continue
            c.rx_packets += 1
            handler = _HANDLERS.get(msg.get_msgId())
            if handler is not None:
                try:
                    handler(self, msg, wall_s)
                except (ValueError, TypeError, OverflowError, struct.error) as err:
                    c.bad_fields += 1  # e.g. a NaN where an integer belongs
                    log.info(
                        "vehicle %d: %s with unusable fields: %s", self.sysid, msg.get_type(), err
                    )

    def _on_heartbeat(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        if msg.type != M.MAV_TYPE_GCS:
            return
        self.gcs_seen = True
        self.gcs_last_wall_s = wall_s
        if self.gcs_lost:
            self.gcs_lost = False
            self.statustext("Data link regained")

    def _on_command_long(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command(msg, msg.command, params, frame=None)

    def _on_command_int(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(msg, msg.command, params, frame=msg.frame)

    def _on_set_mode(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        if self.fw.autopilot == Autopilot.PX4:
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            mode = self.fw.mode_of(main, sub)
        else:
            mode = self.fw.mode_of(msg.custom_mode)
        if mode is not None:
            self.request_mode(mode)

    def _command(
        self, msg: mavlink.MAVLink_message, command: int, p: tuple, *, frame: int | None
    ) -> None:
        handler = COMMANDS.get(command)
        if handler is None:
            result: int | tuple = CommandResult.UNSUPPORTED
        else:
            try:
                result = handler(self, p, frame)
            except (ValueError, OverflowError):  # int(NaN), int(inf): a parameter out of range
                log.info("vehicle %d: command %d with bad parameters %s", self.sysid, command, p)
                result = CommandResult.DENIED
        followup = None
        if isinstance(result, tuple):
            result, followup = result
        self.send(
            self.enc.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )
        if followup is not None:
            followup()


#: message id -> handler(vehicle, message, wall_s); others are counted and ignored
_HANDLERS: dict[int, Callable[[Any, mavlink.MAVLink_message, float], None]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: lambda v, m, t: v._on_heartbeat(m, t),
    M.MAVLINK_MSG_ID_COMMAND_LONG: lambda v, m, t: v._on_command_long(m, t),
    M.MAVLINK_MSG_ID_COMMAND_INT: lambda v, m, t: v._on_command_int(m, t),
    M.MAVLINK_MSG_ID_SET_MODE: lambda v, m, t: v._on_set_mode(m, t),
    M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: lambda v, m, t: v._on_param_request_list(m, t),
    M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: lambda v, m, t: v._on_param_request_read(m, t),
    M.MAVLINK_MSG_ID_PARAM_SET: lambda v, m, t: v._on_param_set(m, t),
    M.MAVLINK_MSG_ID_MISSION_COUNT: lambda v, m, t: v.mission.on_count(m, t),
    M.MAVLINK_MSG_ID_MISSION_ITEM_INT: lambda v, m, t: v.mission.on_item(m, t),
    M.MAVLINK_MSG_ID_MISSION_ITEM: lambda v, m, t: v.mission.on_item(m, t),
    M.MAVLINK_MSG_ID_MISSION_ACK: lambda v, m, t: v.mission.on_ack(m),
    M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: lambda v, m, t: v.mission.on_request_list(m),
    M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: lambda v, m, t: v.mission.on_request(m),
    M.MAVLINK_MSG_ID_MISSION_REQUEST: lambda v, m, t: v.mission.on_request(m),
    M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: lambda v, m, t: v.mission.on_clear_all(m),
    M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: lambda v, m, t: v.mission.on_set_current(m),
}
