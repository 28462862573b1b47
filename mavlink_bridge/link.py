"""The ground station: one MAVLink link to many vehicles, told apart by sysid.

:class:`GroundStation` owns one connection (:mod:`mavlink_bridge.transport`), sends the GCS
heartbeat at 1 Hz as sysid 255, component 190 (``MAV_COMP_ID_MISSIONPLANNER``: ArduPilot only
counts heartbeats from its ``MAV_GCS_SYSID``, 255 by default), watches every vehicle's heartbeat,
turns telemetry into :class:`~mavlink_bridge.state.VehicleState` snapshots and
:class:`~mavlink_bridge.events.SwarmEvent` s, and runs mission transfers
(:mod:`mavlink_bridge.transfer`) and commands, each with its ACK, timeout and bounded retries.

Typical use::

    async with GroundStation("udpin://0.0.0.0:14550", scenario=sc, origin=origin) as gs:
        await gs.wait_vehicles(7, timeout_s=10)
        await gs.upload_mission(1, items)
        await gs.fly_mission(1)
        async for ev in gs.events():
            ...

Everything runs in the caller's event loop; :meth:`close` cancels every background task.
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import math
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.errors import (
    CommandDeniedError,
    CommandTimeoutError,
    ConfigError,
    LinkClosedError,
    VehicleNotFoundError,
)
from mavlink_bridge.events import EventHub, EventKind, LeaveReason, SwarmEvent
from mavlink_bridge.geodesy import GeoOrigin, radii_of_curvature_m
from mavlink_bridge.mission import Firmware, MavCmd, MissionItem, waypoint_cells
from mavlink_bridge.modes import BaseModeFlag, FlightMode, decode_mode, set_mode_params
from mavlink_bridge.signing import SigningConfig, signing_timestamp_now
from mavlink_bridge.state import LinkHealth, SwarmSnapshot, VehicleState
from mavlink_bridge.transport import Endpoint, Transport, open_transport, parse_url
from sim.config import Scenario

__all__ = ["GroundStation", "TransferTimeouts", "LinkStats"]

log = logging.getLogger(__name__)
M = mavlink

_MISSION_PROTOCOL_IDS = frozenset({
    M.MAVLINK_MSG_ID_MISSION_REQUEST, M.MAVLINK_MSG_ID_MISSION_REQUEST_INT, M.MAVLINK_MSG_ID_MISSION_ACK,
    M.MAVLINK_MSG_ID_MISSION_COUNT, M.MAVLINK_MSG_ID_MISSION_ITEM, M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
})
_MAV_TYPE_GCS = 6
_MAV_AUTOPILOT_INVALID = 8
_NON_VEHICLE_TYPES = frozenset({6, 18, 26, 27, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42})  # GCS, ONBOARD_CONTROLLER, GIMBAL, ADSB, ...


@dataclass(frozen=True)
class TransferTimeouts:
    """Timeouts and retry bounds (the mission protocol's defaults).

    :param handshake_s: wait for the first answer (MISSION_COUNT / first request / ACK).
    :param item_s: wait for the next request or item.
    :param max_retries: resends of one message before giving up (the spec: 5).
    :param transfer_attempts: whole transfers tried when one stalls *after* the vehicle has
        answered (a dead link fails after the first: handshake_s * (1 + max_retries)).
    :param command_s: wait for a COMMAND_ACK; :param command_retries: resends of a command.
    :param command_in_progress_s: wait after an ``IN_PROGRESS`` ack.
    """

    handshake_s: float = 1.5
    item_s: float = 0.25
    max_retries: int = 5
    transfer_attempts: int = 3
    command_s: float = 1.0
    command_retries: int = 3
    command_in_progress_s: float = 10.0

    def __post_init__(self) -> None:
        if self.handshake_s <= 0 or self.item_s <= 0 or self.command_s <= 0:
            raise ConfigError("timeouts must be > 0 s")
        if self.max_retries < 0 or self.transfer_attempts < 1 or self.command_retries < 0:
            raise ConfigError("retries must be >= 0 and transfer_attempts >= 1")

    @property
    def dead_link_bound_s(self) -> float:
        """Longest a transfer to a silent vehicle can take before its typed timeout."""
        return self.handshake_s * (1 + self.max_retries)


@dataclass
class LinkStats:
    """Counters of the whole link."""

    rx_bytes: int = 0
    rx_msgs: int = 0
    tx_msgs: int = 0
    bad_packets: int = 0  # garbage, truncated, bad CRC (pymavlink BAD_DATA)
    unsigned_dropped: int = 0
    forged_dropped: int = 0
    replayed_dropped: int = 0
    unknown_sysid_msgs: int = 0

    def to_json(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class _Vehicle:
    sysid: int
    compid: int
    first_seen_s: float
    last_heartbeat_s: float
    firmware: Firmware | None = None
    vehicle_type: int = 0
    base_mode: int = 0
    custom_mode: int = 0
    mode: FlightMode = FlightMode.UNKNOWN
    armed: bool = False
    system_status: int = 0
    lat_deg: float | None = None
    lon_deg: float | None = None
    rel_alt_m: float | None = None
    amsl_m: float | None = None
    ground_speed_m_s: float | None = None
    heading_deg: float | None = None
    cell: tuple[int, int] | None = None
    battery_fraction: float | None = None
    battery_voltage_v: float | None = None
    mission: list[MissionItem] | None = None
    mission_cells: dict[int, tuple[int, int]] = field(default_factory=dict)
    mission_current: int | None = None
    mission_reached: int | None = None
    mission_finished: bool = False
    reached_seqs: set[int] = field(default_factory=set)
    cells_visited: list[tuple[int, int]] = field(default_factory=list)
    lost: bool = False
    left_reason: LeaveReason | None = None
    commanded: dict[FlightMode, float] = field(default_factory=dict)
    msgs: int = 0
    lost_msgs: int = 0
    last_seq: dict[int, int] = field(default_factory=dict)
    rate_count: int = 0
    rate_t0_s: float = 0.0
    rate_msgs_per_s: float = 0.0
    statustext: list[str] = field(default_factory=list)
    stream_requests: int = 0
    stream_request_s: float = -1e9
    mission_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    command_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    mission_inbox: asyncio.Queue | None = None
    command_inbox: asyncio.Queue | None = None


class GroundStation:
    """A MAVLink ground station for a swarm (see the module docstring).

    :param url: connection URL (:func:`mavlink_bridge.transport.parse_url`).
    :param sysid: our system id (255: what ArduPilot expects of a GCS).
    :param compid: our component id (190, MAV_COMP_ID_MISSIONPLANNER).
    :param heartbeat_hz: GCS heartbeat rate.
    :param heartbeat_timeout_s: a vehicle silent this long has *left* (heartbeat lost).
    :param watch_hz: how often the heartbeat watch runs.
    :param scenario: grid, area and strategic demand; with ``origin`` it maps positions to cells.
    :param origin: WGS84 of the area's SW corner.
    :param low_battery_fraction: below this a vehicle *leaves* (default: the scenario's, or 0.2).
    :param signing: MAVLink 2 signing (:class:`~mavlink_bridge.signing.SigningConfig`).
    :param timeouts: transfer and command timeouts.
    :param request_streams_hz: telemetry rate asked of ArduPilot vehicles on join (0: none).
    """

    def __init__(
        self,
        url: str,
        *,
        sysid: int = 255,
        compid: int = 190,
        heartbeat_hz: float = 1.0,
        heartbeat_timeout_s: float = 2.5,
        watch_hz: float = 10.0,
        scenario: Scenario | None = None,
        origin: GeoOrigin | None = None,
        low_battery_fraction: float | None = None,
        signing: SigningConfig | None = None,
        timeouts: TransferTimeouts | None = None,
        request_streams_hz: float = 4.0,
    ) -> None:
        if not 1 <= sysid <= 255:
            raise ConfigError(f"sysid {sysid} is outside 1..255; a ground station normally uses 255")
        if not 0 <= compid <= 255:
            raise ConfigError(f"compid {compid} is outside 0..255; a ground station normally uses 190")
        if heartbeat_hz <= 0 or heartbeat_timeout_s <= 0 or watch_hz <= 0:
            raise ConfigError("heartbeat_hz, heartbeat_timeout_s and watch_hz must be > 0")
        self.endpoint: Endpoint = parse_url(url)
        self.sysid = sysid
        self.compid = compid
        self.heartbeat_hz = heartbeat_hz
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.watch_hz = watch_hz
        self.scenario = scenario
        self.origin = origin
        if low_battery_fraction is None:
            low_battery_fraction = scenario.uav.low_battery_fraction if scenario is not None else 0.2
        self.low_battery_fraction = float(low_battery_fraction)
        self.signing = signing
        self.timeouts = timeouts or TransferTimeouts()
        self.request_streams_hz = request_streams_hz
        self.stats = LinkStats()
        self._mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._mav.robust_parsing = True
        self._streams: dict[tuple[int, int, int], int] = {}
        self._sign_ts = 0
        if signing is not None:
            self._sign_ts = signing.initial_timestamp()
            self._mav.signing.secret_key = bytes(signing.key)
            self._mav.signing.link_id = signing.link_id
            self._mav.signing.sign_outgoing = True
            self._mav.signing.timestamp = self._sign_ts
        self._transport: Transport | None = None
        self._parsers: dict[Any, M.MAVLink] = {}
        self._decoder = M.MAVLink(None)  # decode() only: datagrams are framed by _on_datagram
        self._peer_of: dict[int, Any] = {}
        self._vehicles: dict[int, _Vehicle] = {}
        self._tasks: list[asyncio.Task] = []
        self._hub = EventHub()
        self._visits: dict[tuple[int, int], int] = {}
        self._demand: dict[tuple[int, int], int] = {}
        self._cell_geo: tuple[float, float, float, float, float, float, int, int] | None = None
        if scenario is not None:
            self._demand = {tuple(s.cell): int(s.demand) for s in scenario.strategic}
            if origin is not None:
                mr, nr = radii_of_curvature_m(origin.lat_deg)
                ch, cw = scenario.cell_size_m
                self._cell_geo = (origin.lat_deg, origin.lon_deg, math.radians(1) * float(mr),
                                  math.radians(1) * float(nr) * math.cos(math.radians(origin.lat_deg)),
                                  ch, cw, scenario.grid.rows, scenario.grid.cols)
        self._handlers: dict[int, Callable[[_Vehicle, Any], None]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._on_heartbeat,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._on_sys_status,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._on_position,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._on_battery,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self._on_mission_current,
            M.MAVLINK_MSG_ID_MISSION_ITEM_REACHED: self._on_item_reached,
            M.MAVLINK_MSG_ID_COMMAND_ACK: self._on_command_ack,
            M.MAVLINK_MSG_ID_STATUSTEXT: self._on_statustext,
        }
        for mid in _MISSION_PROTOCOL_IDS:
            self._handlers[mid] = self._on_mission_protocol
        self._closed = False

    # ---- lifecycle ---------------------------------------------------------------------------

    async def start(self) -> GroundStation:
        """Open the link and start the heartbeat and the watch."""
        if self._transport is not None:
            return self
        transport = open_transport(self.endpoint)
        await transport.open(self._on_datagram if transport.datagrams else self._on_data)
        self._transport = transport
        loop = asyncio.get_running_loop()
        self._tasks = [loop.create_task(self._heartbeat_loop(), name="gcs-heartbeat"),
                       loop.create_task(self._watch_loop(), name="gcs-watch")]
        log.info("ground station %d/%d on %s", self.sysid, self.compid, self.endpoint.url)
        return self

    async def close(self) -> None:
        """Cancel every background task, close the link, persist the signing timestamp."""
        tasks, self._tasks = self._tasks, []
        for t in tasks:
            t.cancel()
        for t in tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
        if self._transport is not None:
            await self._transport.close()
            self._transport = None
        if self.signing is not None:
            self.signing.persist_timestamp(self._mav.signing.timestamp)
        self._hub.close()
        self._closed = True

    async def __aenter__(self) -> GroundStation:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def local_address(self) -> tuple[str, int] | None:
        """(host, port) we listen on (``udpin``/``tcpin``; useful with port 0)."""
        return self._transport.local_address if self._transport is not None else None

    # ---- sending -----------------------------------------------------------------------------

    def _pack(self, msg: Any) -> bytes:
        mav = self._mav
        if self.signing is not None:
            mav.signing.timestamp = max(mav.signing.timestamp, signing_timestamp_now())
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self.stats.tx_msgs += 1
        return bytes(buf)

    def send(self, msg: Any, sysid: int | None = None) -> None:
        """Send a pymavlink message to ``sysid``'s address (``None``: every peer)."""
        if self._transport is None:
            raise LinkClosedError("the ground station is not started; call start() first")
        buf = self._pack(msg)
        if sysid is None:
            self._transport.broadcast(buf)
            return
        peer = self._peer_of.get(sysid)
        if peer is None:
            raise VehicleNotFoundError(f"vehicle {sysid}: no heartbeat seen on {self.endpoint.url}", sysid=sysid)
        self._transport.send_to(buf, peer)

    @property
    def encoder(self) -> M.MAVLink:
        """The pymavlink encoder (``gs.encoder.xxx_encode(...)`` builds messages for :meth:`send`)."""
        return self._mav

    # ---- receiving ---------------------------------------------------------------------------

    def _new_parser(self, peer: Any) -> M.MAVLink:
        p = M.MAVLink(None)
        p.robust_parsing = True
        self._parsers[peer] = p
        return p

    def _on_data(self, data: bytes, peer: Any) -> None:
        """Parse a byte stream (TCP, serial) from ``peer`` and handle each message."""
        self.stats.rx_bytes += len(data)
        parser = self._parsers.get(peer) or self._new_parser(peer)
        msgs = parser.parse_buffer(data)
        if msgs:
            for m in msgs:
                self._on_message(m, peer)

    def _on_datagram(self, data: bytes, peer: Any) -> None:
        """Handle one UDP datagram (the telemetry hot path).

        A datagram holds whole frames, so they are cut out here and handed to pymavlink's
        ``decode`` (CRC, unpacking) directly: pymavlink's byte-by-byte stream parser is not
        needed, and a truncated frame cannot spill into the next datagram. Garbage, truncated
        frames and bad CRCs are counted in ``stats.bad_packets`` and skipped.
        """
        self.stats.rx_bytes += len(data)
        decode = self._decoder.decode
        on_message = self._on_message
        n = len(data)
        i = 0
        while i < n:
            b = data[i]
            if b == 0xFD:
                if i + 10 > n:
                    self.stats.bad_packets += 1
                    return
                total = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
            elif b == 0xFE:
                if i + 6 > n:
                    self.stats.bad_packets += 1
                    return
                total = 8 + data[i + 1]
            else:
                j = i + 1
                while j < n and data[j] != 0xFD and data[j] != 0xFE:
                    j += 1
                self.stats.bad_packets += 1
                i = j
                continue
            if i + total > n:
                self.stats.bad_packets += 1
                i += 1
                continue
            try:
                m = decode(bytearray(data) if total == n else bytearray(data[i:i + total]))
            except M.MAVError:
                self.stats.bad_packets += 1
                i += 1
                continue
            i += total
            on_message(m, peer)

    def _check_signature(self, m: Any) -> bool:
        buf = m._msgbuf
        if buf[0] != 0xFD or not buf[2] & 0x01:
            if self.signing.allow_unsigned:  # type: ignore[union-attr]
                return True
            self.stats.unsigned_dropped += 1
            return False
        digest = hashlib.sha256(self.signing.key + bytes(buf[:-6])).digest()[:6]  # type: ignore[union-attr]
        if digest != bytes(buf[-6:]):
            self.stats.forged_dropped += 1
            return False
        stamp = int.from_bytes(buf[-12:-6], "little")
        hdr = m._header
        key = (buf[-13], hdr.srcSystem, hdr.srcComponent)
        last = self._streams.get(key)
        if (last is not None and stamp <= last) or (last is None and stamp + 6_000_000 < self._mav.signing.timestamp):
            self.stats.replayed_dropped += 1
            return False
        self._streams[key] = stamp
        if stamp > self._mav.signing.timestamp:
            self._mav.signing.timestamp = stamp
        return True

    def _on_message(self, m: Any, peer: Any) -> None:
        hdr = m._header
        mid = hdr.msgId
        if mid < 0:
            self.stats.bad_packets += 1
            return
        if self.signing is not None and not self._check_signature(m):
            return
        self.stats.rx_msgs += 1
        sysid = hdr.srcSystem
        v = self._vehicles.get(sysid)
        if v is None:
            if mid != 0 or sysid == self.sysid or not self._join(m, peer):
                self.stats.unknown_sysid_msgs += 1
                return
            v = self._vehicles[sysid]
        if self._peer_of.get(sysid) != peer:
            self._peer_of[sysid] = peer
        v.msgs += 1
        last = v.last_seq.get(hdr.srcComponent)
        if last is not None:
            gap = (hdr.seq - last - 1) & 0xFF
            if gap < 128:
                v.lost_msgs += gap
                v.last_seq[hdr.srcComponent] = hdr.seq
        else:
            v.last_seq[hdr.srcComponent] = hdr.seq
        handler = self._handlers.get(mid)
        if handler is not None:
            handler(v, m)

    def _join(self, hb: Any, peer: Any) -> bool:
        if hb.type in _NON_VEHICLE_TYPES or hb.autopilot == _MAV_AUTOPILOT_INVALID:
            return False
        now = time.monotonic()
        sysid = hb._header.srcSystem
        v = _Vehicle(sysid=sysid, compid=hb._header.srcComponent, first_seen_s=now, last_heartbeat_s=now,
                     rate_t0_s=now)
        v.firmware = Firmware.from_autopilot(hb.autopilot)
        self._vehicles[sysid] = v
        self._peer_of[sysid] = peer
        self._hub.publish(SwarmEvent(EventKind.JOINED, sysid, now,
                                     detail={"firmware": v.firmware.value if v.firmware else None,
                                             "vehicle_type": int(hb.type)}))
        self._request_streams(v, now)
        return True

    def _request_streams(self, v: _Vehicle, now: float) -> None:
        """ArduPilot sends nothing but HEARTBEAT until streams are asked for: ask on join and
        again (at most 5 times, 2 s apart) while no position has come."""
        if v.firmware is not Firmware.ARDUPILOT or self.request_streams_hz <= 0 or self._transport is None:
            return
        if v.lat_deg is not None or v.stream_requests >= 5 or now - v.stream_request_s < 2.0:
            return
        v.stream_requests += 1
        v.stream_request_s = now
        try:
            self.send(self._mav.request_data_stream_encode(v.sysid, v.compid, 0, max(1, int(self.request_streams_hz)), 1),
                      v.sysid)
        except (OSError, LinkClosedError) as err:
            log.warning("vehicle %d: stream request not sent: %s", v.sysid, err)

    # ---- telemetry handlers ------------------------------------------------------------------

    def _on_heartbeat(self, v: _Vehicle, m: Any) -> None:
        if m._header.srcComponent != v.compid and m.autopilot == _MAV_AUTOPILOT_INVALID:
            return  # a camera or gimbal of the vehicle
        now = time.monotonic()
        v.last_heartbeat_s = now
        fw = Firmware.from_autopilot(m.autopilot)
        if fw is not None:
            v.firmware = fw
        v.vehicle_type = m.type
        v.base_mode = m.base_mode
        v.armed = bool(m.base_mode & BaseModeFlag.SAFETY_ARMED)
        v.system_status = m.system_status
        if m.custom_mode != v.custom_mode or v.mode is FlightMode.UNKNOWN:
            v.custom_mode = m.custom_mode
            new = decode_mode(v.firmware, m.base_mode, m.custom_mode)
            old, v.mode = v.mode, new
            if new is not old:
                self._on_mode_change(v, old, new, now)
        if v.lost:
            v.lost = False
            if v.left_reason is LeaveReason.HEARTBEAT_LOST:
                v.left_reason = None
                self._hub.publish(SwarmEvent(EventKind.REJOINED, v.sysid, now, LeaveReason.HEARTBEAT_LOST))
        self._check_rejoin(v, now)
        if (not v.armed and v.mission and not v.mission_finished and v.mission_current == len(v.mission) - 1
                and v.mission[-1].command in (MavCmd.NAV_RETURN_TO_LAUNCH, MavCmd.NAV_LAND)
                and v.mission_reached is not None):
            self._finish(v, now)

    def _on_mode_change(self, v: _Vehicle, old: FlightMode, new: FlightMode, now: float) -> None:
        log.info("vehicle %d mode %s -> %s (armed %s, mission item %s)", v.sysid, old.value, new.value, v.armed,
                 v.mission_current)
        if new not in (FlightMode.RTL, FlightMode.LAND) or old is FlightMode.UNKNOWN:
            return
        asked = v.commanded.get(new)
        if asked is not None and now - asked < 30.0:
            return
        if v.mission and v.mission_current is not None and v.mission_current >= len(v.mission) - 1 and \
                v.mission[-1].command in (MavCmd.NAV_RETURN_TO_LAUNCH, MavCmd.NAV_LAND):
            return  # the mission's own end
        if not v.armed:
            return  # on the ground: nothing to leave
        reason = LeaveReason.UNCOMMANDED_RTL if new is FlightMode.RTL else LeaveReason.UNCOMMANDED_LAND
        if v.left_reason is LeaveReason.HEARTBEAT_LOST:
            # back from a link loss flying home on its own (GCS-loss failsafe): still out of the
            # swarm, now for this reason; it rejoins once it has landed or is given a mode
            log.info("vehicle %d is back on the link in %s, not asked for", v.sysid, new.value)
            v.left_reason = reason
            return
        if v.left_reason is not None:
            return
        self._leave(v, reason, now, mode=new.value)

    def _leave(self, v: _Vehicle, reason: LeaveReason, now: float, **detail: Any) -> None:
        v.left_reason = reason
        self._hub.publish(SwarmEvent(EventKind.LEFT, v.sysid, now, reason, detail=detail))

    def _check_rejoin(self, v: _Vehicle, now: float) -> None:
        r = v.left_reason
        if r is None or r is LeaveReason.HEARTBEAT_LOST:
            return
        battery_ok = v.battery_fraction is None or v.battery_fraction >= self.low_battery_fraction + 0.05
        if r is LeaveReason.LOW_BATTERY and not battery_ok:
            return
        if not battery_ok or (v.armed and v.mode in (FlightMode.RTL, FlightMode.LAND)):
            return  # still flying home, or landing
        if r is LeaveReason.LOW_BATTERY and v.armed:
            return
        v.left_reason = None
        self._hub.publish(SwarmEvent(EventKind.REJOINED, v.sysid, now, r))

    def _on_sys_status(self, v: _Vehicle, m: Any) -> None:
        if m.battery_remaining >= 0:
            self._set_battery(v, m.battery_remaining / 100.0)
        if m.voltage_battery != 65535:
            v.battery_voltage_v = m.voltage_battery / 1000.0

    def _on_battery(self, v: _Vehicle, m: Any) -> None:
        if m.battery_remaining >= 0:
            self._set_battery(v, m.battery_remaining / 100.0)

    def _set_battery(self, v: _Vehicle, fraction: float) -> None:
        v.battery_fraction = fraction
        if fraction < self.low_battery_fraction and v.left_reason is None and not v.lost:
            self._leave(v, LeaveReason.LOW_BATTERY, time.monotonic(), battery_fraction=fraction)
        elif v.left_reason is LeaveReason.LOW_BATTERY:
            self._check_rejoin(v, time.monotonic())

    def _on_position(self, v: _Vehicle, m: Any) -> None:
        lat = m.lat * 1e-7
        lon = m.lon * 1e-7
        v.lat_deg = lat
        v.lon_deg = lon
        v.rel_alt_m = m.relative_alt * 1e-3
        v.amsl_m = m.alt * 1e-3
        v.ground_speed_m_s = math.hypot(m.vx, m.vy) * 0.01
        v.heading_deg = None if m.hdg == 65535 else m.hdg * 0.01
        g = self._cell_geo
        if g is not None:
            y = (lat - g[0]) * g[2]
            x = (((lon - g[1] + 180.0) % 360.0) - 180.0) * g[3]
            ch, cw, rows, cols = g[4], g[5], g[6], g[7]
            if -1e-6 <= x <= cw * cols + 1e-6 and -1e-6 <= y <= ch * rows + 1e-6:
                c = min(int(x // cw), cols - 1)
                r = min(rows - 1 - int(y // ch), rows - 1)
                v.cell = (max(r, 0), max(c, 0))
            else:
                v.cell = None

    def _on_mission_current(self, v: _Vehicle, m: Any) -> None:
        v.mission_current = m.seq
        if getattr(m, "mission_state", 0) == 5 and v.mission and not v.mission_finished:
            self._finish(v, time.monotonic())

    def _on_item_reached(self, v: _Vehicle, m: Any) -> None:
        seq = m.seq
        v.mission_reached = seq
        if seq in v.reached_seqs:
            return
        v.reached_seqs.add(seq)
        cell = v.mission_cells.get(seq)
        if cell is not None:
            v.cells_visited.append(cell)
            self._visits[cell] = self._visits.get(cell, 0) + 1
        if v.mission and seq == len(v.mission) - 1 and not v.mission_finished:
            self._finish(v, time.monotonic())

    def _finish(self, v: _Vehicle, now: float) -> None:
        v.mission_finished = True
        self._hub.publish(SwarmEvent(EventKind.MISSION_FINISHED, v.sysid, now,
                                     detail={"items": len(v.mission or ()), "cells_visited": len(v.cells_visited)}))

    def _on_mission_protocol(self, v: _Vehicle, m: Any) -> None:
        if m.target_system not in (self.sysid, 0):
            return
        q = v.mission_inbox
        if q is not None:
            q.put_nowait(m)

    def _on_command_ack(self, v: _Vehicle, m: Any) -> None:
        tgt = getattr(m, "target_system", 0)
        if tgt not in (self.sysid, 0):
            return
        q = v.command_inbox
        if q is not None:
            q.put_nowait(m)

    def _on_statustext(self, v: _Vehicle, m: Any) -> None:
        text = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
        v.statustext.append(text)
        del v.statustext[:-20]
        log.info("vehicle %d says: %s", v.sysid, text)

    # ---- background loops --------------------------------------------------------------------

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.heartbeat_hz
        next_s = time.monotonic()
        while True:
            if self._transport is not None:
                msg = self._mav.heartbeat_encode(_MAV_TYPE_GCS, _MAV_AUTOPILOT_INVALID, 0, 0, 4)
                try:
                    self._transport.broadcast(self._pack(msg))
                except OSError as err:
                    log.warning("heartbeat send failed: %s", err)
            # a fixed schedule, so the rate does not drift below 1 Hz (vehicles time GCS loss)
            next_s = max(next_s + period, time.monotonic())
            await asyncio.sleep(next_s - time.monotonic())

    async def _watch_loop(self) -> None:
        period = 1.0 / self.watch_hz
        while True:
            await asyncio.sleep(period)
            now = time.monotonic()
            for v in list(self._vehicles.values()):
                self._request_streams(v, now)
                if now - v.rate_t0_s >= 1.0:
                    v.rate_msgs_per_s = (v.msgs - v.rate_count) / (now - v.rate_t0_s)
                    v.rate_count, v.rate_t0_s = v.msgs, now
                if not v.lost and now - v.last_heartbeat_s > self.heartbeat_timeout_s:
                    v.lost = True
                    if v.left_reason is None:
                        self._leave(v, LeaveReason.HEARTBEAT_LOST, now,
                                    silent_s=round(now - v.last_heartbeat_s, 3))
                    # a vehicle that left for another reason (low battery: a silent battery
                    # swap) keeps it, and rejoins on that reason's terms

    # ---- state -------------------------------------------------------------------------------

    def vehicles(self) -> list[int]:
        """Sysids heard on the link (connected or not)."""
        return sorted(self._vehicles)

    def _vehicle(self, sysid: int) -> _Vehicle:
        v = self._vehicles.get(sysid)
        if v is None:
            raise VehicleNotFoundError(f"vehicle {sysid}: no heartbeat seen on {self.endpoint.url}; "
                                       f"vehicles heard: {self.vehicles() or 'none'}", sysid=sysid)
        return v

    def vehicle_state(self, sysid: int) -> VehicleState:
        return self._state_of(self._vehicle(sysid), time.monotonic())

    def _state_of(self, v: _Vehicle, now: float) -> VehicleState:
        age = now - v.last_heartbeat_s
        total = v.msgs + v.lost_msgs
        return VehicleState(
            sysid=v.sysid, firmware=v.firmware, vehicle_type=v.vehicle_type, mode=v.mode,
            custom_mode=v.custom_mode, armed=v.armed, system_status=v.system_status,
            lat_deg=v.lat_deg, lon_deg=v.lon_deg, relative_altitude_m=v.rel_alt_m, altitude_amsl_m=v.amsl_m,
            ground_speed_m_s=v.ground_speed_m_s, heading_deg=v.heading_deg, cell=v.cell,
            battery_fraction=v.battery_fraction, battery_voltage_v=v.battery_voltage_v,
            mission_count=len(v.mission) if v.mission is not None else None,
            mission_current_seq=v.mission_current, mission_reached_seq=v.mission_reached,
            mission_finished=v.mission_finished, cells_visited=tuple(v.cells_visited),
            in_swarm=not v.lost and v.left_reason is None,
            left_reason=v.left_reason.value if v.left_reason else None,
            link=LinkHealth(connected=not v.lost, heartbeat_age_s=age, msgs_received=v.msgs,
                            msgs_lost=v.lost_msgs, loss_fraction=v.lost_msgs / total if total else 0.0,
                            rx_msgs_per_s=v.rate_msgs_per_s),
        )

    def snapshot(self) -> SwarmSnapshot:
        """Every vehicle and the swarm's visits and demand served, now."""
        now = time.monotonic()
        return SwarmSnapshot(time_s=now, vehicles={s: self._state_of(v, now) for s, v in self._vehicles.items()},
                             visits=dict(self._visits), demand=dict(self._demand))

    async def wait_vehicles(self, count: int | None = None, *, sysids: Sequence[int] | None = None,
                            timeout_s: float = 10.0) -> list[int]:
        """Wait until ``count`` vehicles (or all of ``sysids``) are connected; returns the sysids.
        Raises :class:`VehicleNotFoundError` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            connected = [s for s, v in self._vehicles.items() if not v.lost]
            if sysids is not None and all(s in connected for s in sysids):
                return sorted(sysids)
            if sysids is None and len(connected) >= (count or 1):
                return sorted(connected)
            if time.monotonic() >= deadline:
                want = f"sysids {list(sysids)}" if sysids is not None else f"{count or 1} vehicles"
                raise VehicleNotFoundError(f"waited {timeout_s} s for {want} on {self.endpoint.url}; "
                                           f"heard {sorted(connected) or 'none'}")
            await asyncio.sleep(0.02)

    # ---- events ------------------------------------------------------------------------------

    def events(self) -> AsyncIterator[SwarmEvent]:
        """Async iterator over events from now on (ends when the station closes)."""
        return self._hub.stream()

    def on_event(self, callback: Callable[[SwarmEvent], Any]) -> Callable[[], None]:
        """Call ``callback(event)`` on each event; returns the unsubscribe function."""
        return self._hub.subscribe(callback)

    @property
    def event_history(self) -> list[SwarmEvent]:
        return list(self._hub.history)

    # ---- missions ----------------------------------------------------------------------------

    async def upload_mission(self, sysid: int, items: Sequence[MissionItem], *, mission_type: int = 0) -> None:
        """Upload ``items`` (validated first) to vehicle ``sysid``; raises a
        :class:`~mavlink_bridge.errors.MissionResultError` subclass on an error ACK or
        :class:`~mavlink_bridge.errors.MissionTimeoutError`."""
        from mavlink_bridge.transfer import upload

        v = self._vehicle(sysid)
        await upload(self, v, list(items), mission_type=mission_type)
        if mission_type == 0:
            v.mission = list(items)
            v.mission_finished = False
            v.reached_seqs.clear()
            v.mission_reached = None
            v.mission_cells = (waypoint_cells(items, origin=self.origin, scenario=self.scenario)
                               if self.origin is not None and self.scenario is not None else {})

    async def download_mission(self, sysid: int, *, mission_type: int = 0) -> list[MissionItem]:
        """The vehicle's stored mission."""
        from mavlink_bridge.transfer import download

        return await download(self, self._vehicle(sysid), mission_type=mission_type)

    async def clear_mission(self, sysid: int, *, mission_type: int = 0) -> None:
        from mavlink_bridge.transfer import clear

        v = self._vehicle(sysid)
        await clear(self, v, mission_type=mission_type)
        if mission_type == 0:
            v.mission = []
            v.mission_cells = {}

    # ---- commands ----------------------------------------------------------------------------

    async def command_long(self, sysid: int, command: int, params: Sequence[float] = (), *,
                           timeout_s: float | None = None, retries: int | None = None) -> None:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; raises
        :class:`CommandDeniedError` or :class:`CommandTimeoutError`."""
        v = self._vehicle(sysid)
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        timeout_s = self.timeouts.command_s if timeout_s is None else timeout_s
        retries = self.timeouts.command_retries if retries is None else retries
        t0 = time.monotonic()
        async with v.command_lock:
            q: asyncio.Queue = asyncio.Queue()
            v.command_inbox = q
            try:
                for attempt in range(retries + 1):
                    self.send(self._mav.command_long_encode(sysid, v.compid, int(command), min(attempt, 255), *p), sysid)
                    deadline = time.monotonic() + timeout_s
                    while True:
                        remaining = deadline - time.monotonic()
                        if remaining <= 0:
                            break
                        try:
                            ack = await asyncio.wait_for(q.get(), remaining)
                        except TimeoutError:
                            break
                        if ack.command != int(command):
                            continue
                        if ack.result == 5:  # IN_PROGRESS
                            deadline = time.monotonic() + self.timeouts.command_in_progress_s
                            continue
                        if ack.result == 0:
                            return
                        raise CommandDeniedError(sysid=sysid, command=int(command), result=int(ack.result),
                                                 params=tuple(p))
                elapsed = time.monotonic() - t0
                raise CommandTimeoutError(
                    f"vehicle {sysid}: no COMMAND_ACK for command {int(command)} after {retries + 1} tries"
                    f" in {elapsed:.2f} s", sysid=sysid, command=int(command), elapsed_s=elapsed, retries=retries)
            finally:
                v.command_inbox = None

    async def arm(self, sysid: int, *, force: bool = False) -> None:
        await self.command_long(sysid, MavCmd.COMPONENT_ARM_DISARM, (1.0, 21196.0 if force else 0.0))

    async def disarm(self, sysid: int, *, force: bool = False) -> None:
        await self.command_long(sysid, MavCmd.COMPONENT_ARM_DISARM, (0.0, 21196.0 if force else 0.0))

    async def set_mode(self, sysid: int, mode: FlightMode | str) -> None:
        """DO_SET_MODE in the vehicle's firmware's terms (PX4 main/sub, ArduCopter number)."""
        mode = FlightMode(mode)
        v = self._vehicle(sysid)
        fw = v.firmware or Firmware.PX4
        try:
            params = set_mode_params(fw, mode)
        except KeyError:
            raise ConfigError(f"mode {mode.value}: {fw.value} has no such mode") from None
        v.commanded[mode] = time.monotonic()
        await self.command_long(sysid, MavCmd.DO_SET_MODE, params)

    async def takeoff(self, sysid: int, altitude_m: float) -> None:
        await self.command_long(sysid, MavCmd.NAV_TAKEOFF, (0, 0, 0, math.nan, math.nan, math.nan, float(altitude_m)))

    async def start_mission(self, sysid: int, *, first_seq: int = 0, last_seq: int = 0) -> None:
        """MISSION_START (300): fly the uploaded mission (last_seq 0: to its end)."""
        v = self._vehicle(sysid)
        v.mission_finished = False
        v.reached_seqs.clear()  # a new flight: its waypoints count as visits again
        v.mission_reached = None
        await self.command_long(sysid, MavCmd.MISSION_START, (float(first_seq), float(last_seq)))

    async def return_to_launch(self, sysid: int) -> None:
        v = self._vehicle(sysid)
        v.commanded[FlightMode.RTL] = time.monotonic()
        await self.command_long(sysid, MavCmd.NAV_RETURN_TO_LAUNCH)

    async def land(self, sysid: int) -> None:
        v = self._vehicle(sysid)
        v.commanded[FlightMode.LAND] = time.monotonic()
        await self.command_long(sysid, MavCmd.NAV_LAND, (0, 0, 0, math.nan, math.nan, math.nan, 0))

    async def fly_mission(self, sysid: int) -> None:
        """Arm, take off and start the uploaded mission, the way the firmware wants it:
        ArduPilot GUIDED -> arm -> AUTO -> MISSION_START; PX4 arm -> MISSION_START."""
        v = self._vehicle(sysid)
        if v.firmware is Firmware.ARDUPILOT:
            await self.set_mode(sysid, FlightMode.GUIDED)
            await self.arm(sysid)
            await self.set_mode(sysid, FlightMode.MISSION)
        else:
            await self.arm(sysid)
        await self.start_mission(sysid)
