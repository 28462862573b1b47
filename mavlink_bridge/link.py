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

:class:`GroundStation` is the front that owns the connection, the signing clock, the GCS
heartbeat and the heartbeat watch, and wires its parts: the receive path
(:class:`~mavlink_bridge.ingest.LinkIngest`), the view of the vehicles
(:class:`~mavlink_bridge.roster.RosterView`) and the operations on them
(:class:`~mavlink_bridge.operations.VehicleOperations`); framing and signatures are in
:mod:`mavlink_bridge.codec`, join/leave/rejoin in :mod:`mavlink_bridge.membership`.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Collection
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.codec import LinkStats, SignatureCheck
from mavlink_bridge.commands import Commander
from mavlink_bridge.errors import ConfigError, LinkClosedError, VehicleNotFoundError
from mavlink_bridge.events import EventHub
from mavlink_bridge.geodesy import GeoOrigin
from mavlink_bridge.ingest import LinkIngest
from mavlink_bridge.membership import Membership, VehicleRecord, address_text
from mavlink_bridge.operations import VehicleOperations
from mavlink_bridge.roster import RosterView
from mavlink_bridge.signing import SigningConfig, signing_timestamp_now
from mavlink_bridge.telemetry import CellMap, TelemetryHandlers
from mavlink_bridge.transfer import TransferTimeouts
from mavlink_bridge.transport import Endpoint, Transport, open_transport, parse_url
from sim.config import Scenario

log = logging.getLogger(__name__)
M = mavlink

__all__ = ["GroundStation", "TransferTimeouts", "LinkStats"]


class GroundStation(LinkIngest, RosterView, VehicleOperations):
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
    :param admit_sysids: the allow-list of vehicle system ids (``None``: any vehicle). Each
        admitted vehicle is pinned to the source address of its first heartbeat
        (:class:`~mavlink_bridge.ingest.LinkIngest`).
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
        admit_sysids: Collection[int] | None = None,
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
        if admit_sysids is not None:
            bad = sorted(s for s in admit_sysids if not 1 <= int(s) <= 255)
            if bad:
                raise ConfigError(
                    f"admit_sysids: {bad} outside 1..255; list vehicle system ids such as 1,2,3"
                )
        self.endpoint: Endpoint = parse_url(url)
        self.admit_sysids: frozenset[int] | None = (
            frozenset(int(s) for s in admit_sysids) if admit_sysids is not None else None
        )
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
        self._mav: Any = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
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
        self._parsers: dict[Any, Any] = {}  # pymavlink MAVLink parser per stream peer
        self._decoder: Any = M.MAVLink(
            None
        )  # decode() only: datagrams are framed by split_datagram
        self._peer_of: dict[int, Any] = {}
        self._sysids_at: dict[Any, list[int]] = {}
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
            self._demand = {
                (int(s.cell[0]), int(s.cell[1])): int(s.demand) for s in scenario.strategic
            }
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

    def repin(self, sysid: int) -> None:
        """Forget the address vehicle ``sysid`` is pinned to: its next heartbeat, from whatever
        address, pins it again (an operator's decision after an ``address_refused`` event, e.g.
        a vehicle that restarted behind a NAT)."""
        v = self._vehicle(sysid)
        self._unpin(sysid, v.peer)
        v.foreign_peers.clear()
        v.peer = None

    def link_counters(self) -> dict[str, Any]:
        """The link's counters: ``link`` (:class:`~mavlink_bridge.codec.LinkStats`, whole
        link) and ``vehicles`` (per admitted sysid: datagrams, messages, parse errors, bad
        signatures, dropped, lost)."""
        vehicles = {}
        for sysid, v in list(self._vehicles.items()):
            c = v.counters
            vehicles[sysid] = {
                "datagrams": c.datagrams,
                "messages": v.msgs,
                "parse_errors": c.parse_errors,
                "bad_signatures": c.bad_signatures,
                "dropped": c.dropped,
                "lost": v.lost_msgs,
                "address": address_text(v.peer),
            }
        if self._transport is not None:
            self.stats.kernel_dropped = self._transport.kernel_dropped
        link = self.stats.to_json()
        link["bad_signatures"] = self.stats.bad_signatures
        link["heartbeat_losses"] = self._membership.heartbeat_losses
        return {"link": link, "vehicles": vehicles}

    @property
    def encoder(self) -> Any:
        """The pymavlink encoder (``gs.encoder.xxx_encode(...)`` builds messages for :meth:`send`)."""
        return self._mav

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
        due = time.monotonic() + period
        while True:
            await asyncio.sleep(max(0.0, due - time.monotonic()))
            # how late this tick runs: the link loop's own scheduling lag (telemetry first)
            lag_s = time.monotonic() - due
            self.stats.watch_lag_max_ms = max(self.stats.watch_lag_max_ms, int(lag_s * 1000))
            due = max(due + period, time.monotonic())
            # what already waits in the socket is read before anyone is declared silent: a
            # heartbeat that arrived on time is never lost to this loop's own lateness
            if self._transport is not None:
                self._transport.poll()
            now = time.monotonic()
            for v in list(self._vehicles.values()):
                self._request_streams(v, now)
                if now - v.rate_t0_s >= 1.0:
                    v.rate_msgs_per_s = (v.msgs - v.rate_count) / (now - v.rate_t0_s)
                    v.rate_count, v.rate_t0_s = v.msgs, now
            self._membership.watch(now)
