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
import logging
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.codec import LinkStats, SignatureCheck, split_datagram
from mavlink_bridge.commands import Commander
from mavlink_bridge.errors import ConfigError, LinkClosedError, VehicleNotFoundError
from mavlink_bridge.events import EventHub, SwarmEvent
from mavlink_bridge.geodesy import GeoOrigin
from mavlink_bridge.membership import Membership, VehicleRecord
from mavlink_bridge.mission import Firmware, MissionItem, first_flight_seq, waypoint_cells
from mavlink_bridge.modes import FlightMode
from mavlink_bridge.readiness import Readiness, position_estimated, readiness
from mavlink_bridge.signing import SigningConfig, signing_timestamp_now
from mavlink_bridge.state import LinkHealth, SwarmSnapshot, VehicleState
from mavlink_bridge.telemetry import CellMap, TelemetryHandlers
from mavlink_bridge.transport import Endpoint, Transport, open_transport, parse_url
from sim.config import Scenario

__all__ = ["GroundStation", "TransferTimeouts", "LinkStats"]

log = logging.getLogger(__name__)
M = mavlink

_STREAM_REQUESTS_MAX = 5
_STREAM_REQUEST_GAP_S = 2.0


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
            raise ConfigError(
                f"sysid {sysid} is outside 1..255; a ground station normally uses 255"
            )
        if not 0 <= compid <= 255:
            raise ConfigError(
                f"compid {compid} is outside 0..255; a ground station normally uses 190"
            )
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
            low_battery_fraction = (
                scenario.uav.low_battery_fraction if scenario is not None else 0.2
            )
        self.low_battery_fraction = float(low_battery_fraction)
        self.signing = signing
        self.timeouts = timeouts or TransferTimeouts()
        self.request_streams_hz = request_streams_hz
        self.stats = LinkStats()
        self._mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self._mav.robust_parsing = True
        self._signature: SignatureCheck | None = None
        if signing is not None:
            self._mav.signing.secret_key = bytes(signing.key)
            self._mav.signing.link_id = signing.link_id
            self._mav.signing.sign_outgoing = True
            self._mav.signing.timestamp = signing.initial_timestamp()
            self._signature = SignatureCheck(
                signing,
                clock=lambda: self._mav.signing.timestamp,
                advance=self._advance_signing_clock,
            )
        self._transport: Transport | None = None
        self._parsers: dict[Any, M.MAVLink] = {}
        self._decoder = M.MAVLink(None)  # decode() only: datagrams are framed by split_datagram
        self._peer_of: dict[int, Any] = {}
        self._tasks: list[asyncio.Task] = []
        self._hub = EventHub()
        self._membership = Membership(
            publish=self._hub.publish,
            heartbeat_timeout_s=heartbeat_timeout_s,
            low_battery_fraction=self.low_battery_fraction,
        )
        self._vehicles: dict[int, VehicleRecord] = self._membership.records
        self._demand: dict[tuple[int, int], int] = {}
        cell_map = None
        if scenario is not None:
            self._demand = {tuple(s.cell): int(s.demand) for s in scenario.strategic}
            if origin is not None:
                cell_map = CellMap.of(scenario, origin)
        self._telemetry = TelemetryHandlers(
            membership=self._membership, cell_map=cell_map, our_sysid=sysid
        )
        self._handlers = self._telemetry.table
        to = self.timeouts
        self.commands = Commander(
            send=self.send,
            encoder=self._mav,
            vehicle=self._vehicle,
            readiness=self.readiness,
            command_s=to.command_s,
            command_retries=to.command_retries,
            command_in_progress_s=to.command_in_progress_s,
        )
        self._closed = False

    def _advance_signing_clock(self, stamp: int) -> None:
        self._mav.signing.timestamp = stamp

    # ---- lifecycle ---------------------------------------------------------------------------

    async def start(self) -> GroundStation:
        """Open the link and start the heartbeat and the watch."""
        if self._transport is not None:
            return self
        transport = open_transport(self.endpoint)
        await transport.open(self._on_datagram if transport.datagrams else self._on_data)
        self._transport = transport
        loop = asyncio.get_running_loop()
        self._tasks = [
            loop.create_task(self._heartbeat_loop(), name="gcs-heartbeat"),
            loop.create_task(self._watch_loop(), name="gcs-watch"),
        ]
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
            raise VehicleNotFoundError(
                f"vehicle {sysid}: no heartbeat seen on {self.endpoint.url}", sysid=sysid
            )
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
        """Handle one UDP datagram (the telemetry hot path; see :func:`~mavlink_bridge.codec.split_datagram`)."""
        self.stats.rx_bytes += len(data)
        on_message = self._on_message
        split_datagram(
            data,
            decode=self._decoder.decode,
            stats=self.stats,
            on_message=lambda m: on_message(m, peer),
        )

    def _on_message(self, m: Any, peer: Any) -> None:
        hdr = m._header
        mid = hdr.msgId
        if mid < 0:
            self.stats.bad_packets += 1
            return
        if self._signature is not None and not self._signature.accept(m, self.stats):
            return
        self.stats.rx_msgs += 1
        sysid = hdr.srcSystem
        v = self._vehicles.get(sysid)
        if v is None:
            if mid != M.MAVLINK_MSG_ID_HEARTBEAT or sysid == self.sysid or not self._join(m, peer):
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
        now = time.monotonic()
        sysid = hb._header.srcSystem
        self._peer_of[sysid] = (
            peer  # before the event: a subscriber may command the vehicle at once
        )
        v = self._membership.join(
            sysid=sysid,
            compid=hb._header.srcComponent,
            mav_type=hb.type,
            autopilot=hb.autopilot,
            now_s=now,
        )
        if v is None:
            del self._peer_of[sysid]
            return False
        self._request_streams(v, now)
        return True

    def _request_streams(self, v: VehicleRecord, now: float) -> None:
        """ArduPilot sends nothing but HEARTBEAT until streams are asked for: ask on join and
        again (at most 5 times, 2 s apart) while no position has come."""
        if (
            v.firmware is not Firmware.ARDUPILOT
            or self.request_streams_hz <= 0
            or self._transport is None
        ):
            return
        if (
            v.lat_deg is not None
            or v.stream_requests >= _STREAM_REQUESTS_MAX
            or now - v.stream_request_s < _STREAM_REQUEST_GAP_S
        ):
            return
        v.stream_requests += 1
        v.stream_request_s = now
        try:
            self.send(
                self._mav.request_data_stream_encode(
                    v.sysid,
                    v.compid,
                    M.MAV_DATA_STREAM_ALL,
                    max(1, int(self.request_streams_hz)),
                    1,
                ),
                v.sysid,
            )
        except (OSError, LinkClosedError) as err:
            log.warning("vehicle %d: stream request not sent: %s", v.sysid, err)

    # ---- background loops --------------------------------------------------------------------

    async def _heartbeat_loop(self) -> None:
        period = 1.0 / self.heartbeat_hz
        next_s = time.monotonic()
        while True:
            if self._transport is not None:
                msg = self._mav.heartbeat_encode(
                    M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE
                )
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
            self._membership.watch(now)

    # ---- state -------------------------------------------------------------------------------

    def vehicles(self) -> list[int]:
        """Sysids heard on the link (connected or not)."""
        return sorted(self._vehicles)

    def _vehicle(self, sysid: int) -> VehicleRecord:
        v = self._vehicles.get(sysid)
        if v is None:
            raise VehicleNotFoundError(
                f"vehicle {sysid}: no heartbeat seen on {self.endpoint.url}; "
                f"vehicles heard: {self.vehicles() or 'none'}",
                sysid=sysid,
            )
        return v

    def readiness(self, sysid: int) -> Readiness:
        """Whether vehicle ``sysid`` may be armed, from its own reports, and why not."""
        return readiness(self._vehicle(sysid), low_battery_fraction=self.low_battery_fraction)

    def vehicle_state(self, sysid: int) -> VehicleState:
        return self._state_of(self._vehicle(sysid), time.monotonic())

    def _state_of(self, v: VehicleRecord, now: float) -> VehicleState:
        age = now - v.last_heartbeat_s
        total = v.msgs + v.lost_msgs
        r = readiness(v, low_battery_fraction=self.low_battery_fraction)
        return VehicleState(
            sysid=v.sysid,
            firmware=v.firmware,
            vehicle_type=v.vehicle_type,
            mode=v.mode,
            custom_mode=v.custom_mode,
            armed=v.armed,
            system_status=v.system_status,
            lat_deg=v.lat_deg,
            lon_deg=v.lon_deg,
            relative_altitude_m=v.rel_alt_m,
            altitude_amsl_m=v.amsl_m,
            ground_speed_m_s=v.ground_speed_m_s,
            heading_deg=v.heading_deg,
            cell=v.cell,
            battery_fraction=v.battery_fraction,
            battery_voltage_v=v.battery_voltage_v,
            mission_count=len(v.mission) if v.mission is not None else None,
            mission_current_seq=v.mission_current,
            mission_reached_seq=v.mission_reached,
            mission_finished=v.mission_finished,
            cells_visited=tuple(v.cells_visited),
            reached_seqs=tuple(sorted(v.reached_seqs)),
            in_swarm=not v.lost and v.left_reason is None,
            left_reason=v.left_reason.value if v.left_reason else None,
            ready=r.ready,
            not_ready_reason=r.reason,
            position_estimated=position_estimated(v),
            link=LinkHealth(
                connected=not v.lost,
                heartbeat_age_s=age,
                msgs_received=v.msgs,
                msgs_lost=v.lost_msgs,
                loss_fraction=v.lost_msgs / total if total else 0.0,
                rx_msgs_per_s=v.rate_msgs_per_s,
            ),
        )

    def snapshot(self) -> SwarmSnapshot:
        """Every vehicle and the swarm's visits and demand served, now."""
        now = time.monotonic()
        return SwarmSnapshot(
            time_s=now,
            vehicles={s: self._state_of(v, now) for s, v in self._vehicles.items()},
            visits=dict(self._membership.visits),
            demand=dict(self._demand),
        )

    async def wait_vehicles(
        self,
        count: int | None = None,
        *,
        sysids: Sequence[int] | None = None,
        timeout_s: float = 10.0,
    ) -> list[int]:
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
                raise VehicleNotFoundError(
                    f"waited {timeout_s} s for {want} on {self.endpoint.url}; "
                    f"heard {sorted(connected) or 'none'}"
                )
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

    async def upload_mission(
        self,
        sysid: int,
        items: Sequence[MissionItem],
        *,
        mission_type: int = M.MAV_MISSION_TYPE_MISSION,
    ) -> None:
        """Upload ``items`` (validated first) to vehicle ``sysid``; raises a
        :class:`~mavlink_bridge.errors.MissionResultError` subclass on an error ACK or
        :class:`~mavlink_bridge.errors.MissionTimeoutError`."""
        from mavlink_bridge.transfer import upload

        v = self._vehicle(sysid)
        await upload(self, v, list(items), mission_type=mission_type)
        if mission_type == M.MAV_MISSION_TYPE_MISSION:
            v.mission = list(items)
            v.mission_finished = False
            v.reached_seqs.clear()
            v.mission_reached = None
            v.mission_cells = (
                waypoint_cells(items, origin=self.origin, scenario=self.scenario)
                if self.origin is not None and self.scenario is not None
                else {}
            )

    async def download_mission(
        self, sysid: int, *, mission_type: int = M.MAV_MISSION_TYPE_MISSION
    ) -> list[MissionItem]:
        """The vehicle's stored mission."""
        from mavlink_bridge.transfer import download

        return await download(self, self._vehicle(sysid), mission_type=mission_type)

    async def clear_mission(
        self, sysid: int, *, mission_type: int = M.MAV_MISSION_TYPE_MISSION
    ) -> None:
        from mavlink_bridge.transfer import clear

        v = self._vehicle(sysid)
        await clear(self, v, mission_type=mission_type)
        if mission_type == M.MAV_MISSION_TYPE_MISSION:
            v.mission = []
            v.mission_cells = {}

    # ---- commands (see :class:`~mavlink_bridge.commands.Commander`) ----------------------------

    async def command_long(
        self,
        sysid: int,
        command: int,
        params: Sequence[float] = (),
        *,
        timeout_s: float | None = None,
        retries: int | None = None,
    ) -> None:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; raises
        :class:`~mavlink_bridge.errors.CommandDeniedError` or
        :class:`~mavlink_bridge.errors.CommandTimeoutError`."""
        await self.commands.command_long(
            sysid, command, params, timeout_s=timeout_s, retries=retries
        )

    async def arm(self, sysid: int, *, force: bool = False) -> None:
        await self.commands.arm(sysid, force=force)

    async def disarm(self, sysid: int, *, force: bool = False) -> None:
        await self.commands.disarm(sysid, force=force)

    async def set_mode(self, sysid: int, mode: FlightMode | str) -> None:
        """DO_SET_MODE in the vehicle's firmware's terms (PX4 main/sub, ArduCopter number)."""
        await self.commands.set_mode(sysid, mode)

    async def takeoff(self, sysid: int, altitude_m: float) -> None:
        await self.commands.takeoff(sysid, altitude_m)

    async def start_mission(self, sysid: int, *, first_seq: int = 0, last_seq: int = 0) -> None:
        """MISSION_START (300): fly the uploaded mission (last_seq 0: to its end)."""
        self._membership.new_flight(self._vehicle(sysid))
        await self.commands.start_mission(sysid, first_seq=first_seq, last_seq=last_seq)

    async def return_to_launch(self, sysid: int) -> None:
        await self.commands.return_to_launch(sysid)

    async def land(self, sysid: int) -> None:
        await self.commands.land(sysid)

    async def set_current(
        self, sysid: int, seq: int, *, attempts: int = 3, confirm_s: float = 1.5
    ) -> None:
        """Make ``seq`` the current item, confirmed by MISSION_CURRENT (bounded retries; raises
        :class:`~mavlink_bridge.errors.MissionSetCurrentError`)."""
        await self.commands.set_current(sysid, seq, attempts=attempts, confirm_s=confirm_s)

    async def arm_when_ready(self, sysid: int, *, timeout_s: float = 30.0) -> None:
        """Arm once the vehicle reports itself ready, retrying a refused arm until ``timeout_s``
        (raises :class:`~mavlink_bridge.errors.NotReadyError`)."""
        await self.commands.arm_when_ready(sysid, timeout_s=timeout_s)

    async def fly_mission(self, sysid: int, *, ready_timeout_s: float = 30.0) -> None:
        """Arm (once ready), take off and start the uploaded mission, the way the firmware
        wants it: ArduPilot GUIDED -> arm -> AUTO -> MISSION_START; PX4 arm -> MISSION_START."""
        v = self._vehicle(sysid)
        if v.firmware is Firmware.ARDUPILOT:
            await self.set_mode(sysid, FlightMode.GUIDED)
            await self.arm_when_ready(sysid, timeout_s=ready_timeout_s)
            await self.set_mode(sysid, FlightMode.MISSION)
        else:
            await self.arm_when_ready(sysid, timeout_s=ready_timeout_s)
        await self.start_mission(sysid)

    async def upload_replan(self, sysid: int, items: Sequence[MissionItem]) -> None:
        """Upload a new mission to an airborne vehicle without letting it act on item numbers:
        a vehicle flying its mission is put in HOLD (PX4 AUTO.LOITER, ArduCopter LOITER) first,
        since ArduCopter in AUTO would at once re-read the command at its *current index* of the
        new mission (the new mission's RTL, if the index falls on it). Then :meth:`fly_replanned`."""
        if self._vehicle(sysid).mode is FlightMode.MISSION:
            await self.set_mode(sysid, FlightMode.HOLD)
        await self.upload_mission(sysid, items)

    async def fly_replanned(self, sysid: int) -> None:
        """Fly a mission just uploaded to an airborne vehicle from its first item.

        Neither firmware can be trusted to do so by itself: ArduCopter, in AUTO, re-reads the
        command at its *current index* of the new mission and ignores MISSION_START while a
        mission runs; a vehicle hovering at the end of its last mission stays there. So: the
        current item set to the first flown item (seq 1 on ArduPilot, 0 on PX4) and confirmed by
        MISSION_CURRENT, then mission mode -- whatever item numbers the old mission had."""
        v = self._vehicle(sysid)
        self._membership.new_flight(v)
        await self.set_current(sysid, first_flight_seq(v.firmware or Firmware.PX4))
        await self.set_mode(
            sysid, FlightMode.MISSION
        )  # always: the heartbeat's mode may be a second old
