"""The emulator's edge: sockets, the event loop, the tick, and the thread-safe public API.

One non-blocking UDP socket per vehicle, read with ``loop.add_reader`` (no transports, so a
vehicle can join synchronously from any API call). A periodic tick steps all vehicles in one
numpy call, runs their discrete logic, their wall-clock timers and their telemetry.

Why this file stays ~540 lines (over the house's ~500): it is the one owner of the sockets
and the thread-safe public API, and each public method is a short hop onto the loop (``_call``
of :class:`~sim.emulator.loop_host.LoopHost`, which also holds the thread form). What does not
touch sockets or the loop lives elsewhere: argument checks, the vehicle configuration and the
signing-state file in :mod:`sim.emulator.swarm_setup`, the fleet's physics step in
:meth:`~sim.emulator.fleet_arrays.FleetArrays.step`, each vehicle's logic in :mod:`sim.emulator.vehicle`
and its parts, the control port in :mod:`sim.emulator.control_port`.
"""

from __future__ import annotations

import asyncio
import logging
import math
import socket
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sim.config import Scenario, load_scenario
from sim.emulator.fleet_arrays import FleetArrays
from sim.emulator.loop_host import EmulatorTimeoutError, LoopHost
from sim.emulator.swarm_setup import (
    check_swarm_arguments,
    load_signing_state,
    save_signing_state,
    start_positions_m,
    vehicle_config,
)
from sim.emulator.types import (
    EmulatorError,
    Fault,
    Kinematics,
    MissionEndAction,
    MissionItem,
    UnknownVehicleError,
    VehiclePhase,
    VehicleSnapshot,
)
from sim.emulator.vehicle import Vehicle
from sim.geo import DEFAULT_ORIGIN
from sim.mavlink_enums import Firmware

__all__ = ["EmulatorSwarm", "EmulatorTimeoutError"]

log = logging.getLogger(__name__)

#: longest simulated step; a tick at high speedup is cut into steps no longer than this (a
#: vehicle loses at most one step's flight at each waypoint it reaches)
MAX_STEP_S = 0.2
#: ...but never more steps per tick than this, so a huge speedup cannot make ticks run late,
#: then longer, then later still
MAX_STEPS_PER_TICK = 100
#: fastest tick (100 Hz); stream rates above half of it are not met
MIN_TICK_S = 0.01
_RECV_BATCH = 64
_SPARE_SPACING_M = 5.0


class EmulatorSwarm(LoopHost):
    """N emulated PX4-like quadrotors in one process; see the package docstring for the API.

    Why one class of ~470 lines: it is the only owner of the sockets and the thread-safe API
    (the module docstring lists what lives elsewhere); a third of it is this docstring and the
    argument list.

    :param n_vehicles: vehicles at start, sysids 1..N.
    :param base_port: vehicle sysid listens on ``base_port + sysid - 1``; 0 picks free ports
        (read :attr:`ports`).
    :param gcs_host: ground-station host every vehicle sends to.
    :param gcs_port: ground-station UDP port; ``None``: only answer peers that wrote first.
    :param bind_host: address the vehicle sockets bind to.
    :param home_lat_lon: origin of the local frame = south-west corner of the scenario area.
        Vehicle i starts at the centre of the scenario's start cell i (further vehicles in a row
        10 m south of the area).
    :param speedup: simulated seconds per wall second (flight, hold, energy, recharge).
    :param scenario: a :class:`sim.config.Scenario`, a YAML/JSON path, or ``None`` (the paper's).
    :param signing_key: 32-byte MAVLink 2 signing key, or ``None`` for no signing.
    :param signing_state_file: JSON file where each vehicle's signing timestamps (its own and
        the last one per incoming stream) are kept across restarts, so a packet captured before
        a restart is still a replay after it; ``None``: in memory only.
    :param telemetry_hz: GLOBAL_POSITION_INT rate (wall Hz).
    :param gcs_timeout_s: GCS heartbeat loss (wall s) before RTL; ``None`` disables.
    :param recharge_s: simulated seconds a low-battery vehicle is away; ``None``: gone for good.
    :param seed: seed of the one random generator (link faults, telemetry phase).
    :param control_port: serve the HTTP control interface on 127.0.0.1:PORT (0: any free port,
        read :attr:`control_port`); ``None``: no control port.
    :param stream_rates_hz: telemetry rates by message name (``{"BATTERY_STATUS": 2.0}``).
    :param mission_end_action: what a vehicle does after its last mission item (``None``: what
        its firmware does: PX4 loiters, ArduCopter hovers in AUTO).
    :param firmware: the vehicles' personality, ``px4`` or ``ardupilot``
        (:mod:`sim.emulator.firmware`).
    :param estimator_ready_s: simulated seconds after boot before a vehicle has a position
        estimate and may arm.
    :param kinematics: ``point`` (constant speeds from the scenario, the paper's model) or
        ``firmware`` (the personality's default speed, acceleration, climb and acceptance radius,
        stopping at every waypoint).
    :param vehicle_options: any other :class:`VehicleConfig` field by name.
    :param recharge_on_land: a vehicle on the ground and disarmed gets a full battery at once
        (a crew swapping packs between missions; :meth:`recharge` does it for one vehicle).
    """

    def __init__(
        self,
        n_vehicles: int = 1,
        *,
        base_port: int = 14540,
        gcs_host: str = "127.0.0.1",
        gcs_port: int | None = 14550,
        bind_host: str = "127.0.0.1",
        home_lat_lon: tuple[float, float] = (DEFAULT_ORIGIN.lat_deg, DEFAULT_ORIGIN.lon_deg),
        speedup: float = 1.0,
        scenario: Scenario | str | Path | None = None,
        signing_key: bytes | None = None,
        signing_state_file: str | Path | None = None,
        telemetry_hz: float = 10.0,
        gcs_timeout_s: float | None = 10.0,
        recharge_s: float | None = 60.0,
        seed: int = 0,
        control_port: int | None = None,
        stream_rates_hz: Mapping[str, float] | None = None,
        mission_end_action: MissionEndAction | None = None,
        firmware: Firmware | str = Firmware.PX4,
        estimator_ready_s: float = 0.0,
        kinematics: Kinematics | str = Kinematics.POINT,
        vehicle_options: Mapping[str, Any] | None = None,
        recharge_on_land: bool = False,
    ) -> None:
        rates = check_swarm_arguments(
            n_vehicles=n_vehicles,
            base_port=base_port,
            gcs_port=gcs_port,
            speedup=speedup,
            telemetry_hz=telemetry_hz,
            home_lat_lon=home_lat_lon,
            signing_key=signing_key,
            gcs_timeout_s=gcs_timeout_s,
            recharge_s=recharge_s,
            firmware=firmware,
            kinematics=kinematics,
            estimator_ready_s=estimator_ready_s,
            stream_rates_hz=stream_rates_hz,
        )
        lat, lon = home_lat_lon
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        cfg = vehicle_config(
            self.scenario,
            rates=rates,
            gcs_timeout_s=gcs_timeout_s,
            recharge_s=recharge_s,
            mission_end_action=mission_end_action,
            firmware=firmware,
            estimator_ready_s=estimator_ready_s,
            kinematics=kinematics,
            vehicle_options=vehicle_options,
        )
        self.config = cfg
        self.n_initial = n_vehicles
        self.base_port = base_port
        self.gcs_host = gcs_host
        self.gcs_port = gcs_port
        self.bind_host = bind_host
        self.origin_lat_lon = (float(lat), float(lon))
        self.speedup = float(speedup)
        self.recharge_on_land = bool(recharge_on_land)
        self.signing_key = signing_key
        self.signing_state_file = Path(signing_state_file) if signing_state_file else None
        self._signing_saved: dict[str, Any] = load_signing_state(
            self.signing_state_file, enabled=signing_key is not None
        )
        self.telemetry_hz = float(telemetry_hz)
        self.tick_s = max(MIN_TICK_S, 1.0 / max(20.0, 2.0 * max(rates.values())))
        self._control_port_req = control_port
        self.control_port: int | None = None
        self._rng = np.random.default_rng(seed)
        self._starts_m = start_positions_m(self.scenario, origin_lat_lon=self.origin_lat_lon)

        self.fleet = FleetArrays()
        self._vehicles: dict[int, Vehicle] = {}
        self._socks: dict[int, socket.socket] = {}
        self._gcs_addr: tuple[str, int] | None = None
        self.sim_time_s = 0.0
        self._last_tick_wall = 0.0
        self._tick_task: asyncio.Task | None = None
        self._control_server: asyncio.Server | None = None
        LoopHost.__init__(self, thread_name="swarmplan-emulator")
        self._stopped = False
        #: ticks run and their total processing time (s): the benchmark reads these
        self.ticks = 0
        self.tick_busy_s = 0.0
        #: ticks that raised (logged); tests assert it stays 0
        self.tick_errors = 0

    # == lifecycle: on the caller's loop ===================================================
    async def astart(self) -> EmulatorSwarm:
        """Run on the running event loop (the caller's); pair with :meth:`astop`."""
        if self._running:
            raise EmulatorError("astart(): already running")
        if self._stopped:
            raise EmulatorError("a stopped swarm cannot be restarted; make a new EmulatorSwarm")
        loop = self._bind_running_loop()
        self._gcs_addr = None
        if self.gcs_port is not None:
            try:
                infos = socket.getaddrinfo(
                    self.gcs_host, self.gcs_port, socket.AF_INET, socket.SOCK_DGRAM
                )
            except socket.gaierror as err:
                raise EmulatorError(f"gcs_host: cannot resolve {self.gcs_host!r}: {err}") from None
            self._gcs_addr = (str(infos[0][4][0]), self.gcs_port)
        self._last_tick_wall = loop.time()
        self._running = True
        try:
            for _ in range(self.n_initial - len(self._vehicles)):
                self._add_vehicle_now()
            if self._control_port_req is not None:
                from sim.emulator.control_port import serve_control

                self._control_server = await serve_control(
                    self, host="127.0.0.1", port=self._control_port_req
                )
                self.control_port = self._control_server.sockets[0].getsockname()[1]
        except (OSError, EmulatorError):
            await self.astop()
            raise
        self._tick_task = loop.create_task(self._tick_loop(), name="emulator-tick")
        log.info(
            "emulator: %d vehicles on ports %s, GCS %s",
            len(self._vehicles),
            self.ports,
            self._gcs_addr,
        )
        return self

    async def astop(self) -> None:
        """Cancel the tick, stop the control port, close every socket."""
        self._running = False
        self._stopped = True
        task, self._tick_task = self._tick_task, None
        if task is not None:
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                pass
        server, self._control_server = self._control_server, None
        if server is not None:
            server.close()
            await server.wait_closed()
        for sysid in list(self._socks):
            self._close_socket(sysid)
        save_signing_state(
            self.signing_state_file,
            enabled=self.signing_key is not None,
            saved=self._signing_saved,
            records={sysid: v.signing_record() for sysid, v in self._vehicles.items()},
        )

    async def __aenter__(self) -> EmulatorSwarm:
        return await self.astart()

    async def __aexit__(self, *exc: object) -> None:
        await self.astop()

    # == public run-time API (any thread) ==================================================
    @property
    def running(self) -> bool:
        return self._running

    @property
    def ports(self) -> dict[int, int]:
        """UDP port of every vehicle still on its socket (killed ones are gone), by sysid."""
        if self._running:
            return self._call(self._ports_now)
        return self._ports_now()

    def _ports_now(self) -> dict[int, int]:
        return {sysid: v.port for sysid, v in self._vehicles.items() if sysid in self._socks}

    @property
    def sysids(self) -> list[int]:
        """Every sysid ever in the swarm (killed, recharging or left included)."""
        if self._running:
            return self._call(lambda: sorted(self._vehicles))
        return sorted(self._vehicles)

    def add_vehicle(self) -> int:
        """A vehicle joins at run time (next free sysid, its own port); returns its sysid."""
        return self._call(self._add_vehicle_now)

    def kill(self, sysid: int) -> None:
        """The vehicle vanishes: socket closed, no more packets, never comes back."""
        self._call(self._kill_now, sysid)

    def inject(self, sysid: int | None, fault: Fault) -> None:
        """Apply a :class:`Fault` to one vehicle, or to every vehicle with ``sysid=None``."""
        self._call(self._inject_now, sysid, fault)

    def recharge(self, sysid: int) -> float:
        """The operator swaps vehicle ``sysid``'s battery for a full one: only on the ground and
        disarmed (:class:`EmulatorError` otherwise). Returns the share it had before."""
        return float(self._call(self._recharge_now, sysid))

    def vehicle_state(self, sysid: int) -> VehicleSnapshot:
        """A consistent snapshot of one vehicle."""
        if not self._running:
            return self._snapshot_now(sysid)
        return self._call(self._snapshot_now, sysid)

    def stored_plan(self, sysid: int, mission_type: int) -> tuple[MissionItem, ...]:
        """What vehicle ``sysid`` stores for ``mission_type`` (0 mission, 1 fence, 2 rally)."""
        if not self._running:
            return self._vehicle(sysid).mission.plans.get(int(mission_type), ())
        return self._call(lambda: self._vehicle(sysid).mission.plans.get(int(mission_type), ()))

    def states(self) -> dict[int, VehicleSnapshot]:
        """Snapshots of every vehicle, by sysid."""
        if not self._running:
            return self._all_now()
        return self._call(self._all_now)

    def wait_until(
        self,
        sysid: int,
        predicate: Callable[[VehicleSnapshot], bool],
        *,
        timeout_s: float,
        poll_s: float = 0.02,
    ) -> VehicleSnapshot:
        """Poll one vehicle until ``predicate(snapshot)`` holds; raises EmulatorTimeoutError.

        Blocks the calling thread: from code on the swarm's own loop use :meth:`await_until`.
        """
        if self._running and self._on_loop_thread():
            raise EmulatorError("wait_until() would block the emulator's loop; use await_until()")
        deadline = time.monotonic() + timeout_s
        while True:
            snap = self.vehicle_state(sysid)
            if predicate(snap):
                return snap
            if time.monotonic() >= deadline:
                raise EmulatorTimeoutError(
                    f"wait_until: condition not met within {timeout_s} s (last: {snap})"
                )
            time.sleep(poll_s)

    async def await_until(
        self,
        sysid: int,
        predicate: Callable[[VehicleSnapshot], bool],
        *,
        timeout_s: float,
        poll_s: float = 0.02,
    ) -> VehicleSnapshot:
        """:meth:`wait_until` for asyncio callers (any loop, the swarm's included)."""
        deadline = time.monotonic() + timeout_s
        while True:
            if self._running and not self._on_loop_thread():
                loop = asyncio.get_running_loop()
                snap = await loop.run_in_executor(None, self.vehicle_state, sysid)
            else:
                snap = self.vehicle_state(sysid)
            if predicate(snap):
                return snap
            if time.monotonic() >= deadline:
                raise EmulatorTimeoutError(
                    f"await_until: condition not met within {timeout_s} s (last: {snap})"
                )
            await asyncio.sleep(poll_s)

    # == loop-thread internals =============================================================
    def _vehicle(self, sysid: int) -> Vehicle:
        try:
            return self._vehicles[sysid]
        except KeyError:
            raise UnknownVehicleError(
                f"no vehicle {sysid}; known sysids {self.sysids}", sysid=sysid
            ) from None

    def _home_m(self, index: int) -> tuple[float, float]:
        if index < len(self._starts_m):
            x, y = self._starts_m[index]
            return float(x), float(y)
        k = index - len(self._starts_m)
        return (k + 0.5) * _SPARE_SPACING_M, -10.0

    def _add_vehicle_now(self) -> int:
        sysid = max(self._vehicles, default=0) + 1
        if sysid > 255:
            raise EmulatorError("add_vehicle: all 255 MAVLink sysids are taken")
        port = 0 if self.base_port == 0 else self.base_port + sysid - 1
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setblocking(False)
            sock.bind((self.bind_host, port))
        except OSError as err:
            sock.close()
            raise EmulatorError(
                f"cannot bind UDP {self.bind_host}:{port}: {err.strerror}; pick another --base-port or 0",
                sysid=sysid,
            ) from None
        port = sock.getsockname()[1]
        slot = self.fleet.add_slot()

        def sendto(data: bytes, addr: tuple[str, int], _sock: socket.socket = sock) -> None:
            try:
                _sock.sendto(data, addr)
            except (BlockingIOError, ConnectionRefusedError):
                pass  # a full buffer or an ICMP refusal: UDP may lose packets
            except OSError as err:
                log.debug("vehicle %d: sendto %s failed: %s", sysid, addr, err)

        wall = self._loop.time() if self._loop is not None else 0.0
        v = Vehicle(
            sysid=sysid,
            slot=slot,
            port=port,
            fleet=self.fleet,
            config=self.config,
            home_m=self._home_m(slot),
            origin=self.origin_lat_lon,
            rng=self._rng,
            signing_key=self.signing_key,
            gcs_addr=self._gcs_addr,
            sendto=sendto,
            wall_s=wall,
            sim_s=self.sim_time_s,
            on_stream_period=self._stream_period,
        )
        v.sim_s = self.sim_time_s
        saved = self._signing_saved.get(str(sysid))
        if saved is not None:
            v.restore_signing(saved)
        self._vehicles[sysid] = v
        self._socks[sysid] = sock
        assert self._loop is not None
        self._loop.add_reader(sock.fileno(), self._readable, sysid)
        log.info("vehicle %d joined on UDP %d", sysid, port)
        return sysid

    def _stream_period(self, period_s: float) -> None:
        """A ground station asked for a faster stream: tick at twice its rate (<= 100 Hz)."""
        self.tick_s = max(MIN_TICK_S, min(self.tick_s, period_s / 2.0))

    def _readable(self, sysid: int) -> None:
        sock = self._socks.get(sysid)
        v = self._vehicles.get(sysid)
        if sock is None or v is None:
            return
        now = self._loop.time() if self._loop is not None else 0.0
        for _ in range(_RECV_BATCH):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as err:  # e.g. ICMP errors surfacing on a UDP socket
                log.debug("vehicle %d: recv error %s", sysid, err)
                return
            v.datagram(data, addr, now)

    def _close_socket(self, sysid: int) -> None:
        sock = self._socks.pop(sysid, None)
        if sock is None:
            return
        if self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(sock.fileno())
        sock.close()

    def _kill_now(self, sysid: int) -> None:
        v = self._vehicle(sysid)
        v.phase = VehiclePhase.KILLED
        f, s = self.fleet, v.slot
        f.moving[s] = f.airborne[s] = f.collecting[s] = False
        self._close_socket(sysid)
        log.info("vehicle %d killed", sysid)

    def _inject_now(self, sysid: int | None, fault: Fault) -> None:
        targets = list(self._vehicles.values()) if sysid is None else [self._vehicle(sysid)]
        now = self._loop.time() if self._loop is not None else 0.0
        for v in targets:
            v.link.apply(fault, now)
            if fault.battery_fraction is not None:
                self.fleet.used_j[v.slot] = self.config.battery_j * (1.0 - fault.battery_fraction)
            log.info("vehicle %d: fault %s", v.sysid, fault)

    def _recharge_now(self, sysid: int) -> float:
        v = self._vehicle(sysid)
        if v.phase is not VehiclePhase.ACTIVE:
            raise EmulatorError(f"vehicle {sysid} is {v.phase.value}: it cannot be recharged")
        if v.armed or self.fleet.airborne[v.slot]:
            raise EmulatorError(
                f"vehicle {sysid} is armed or in the air: land and disarm it before a battery swap"
            )
        before = v.battery_fraction
        self.fleet.used_j[v.slot] = 0.0
        log.info("vehicle %d: battery swapped (%.0f %% -> 100 %%)", sysid, 100 * before)
        return before

    def _recharge_landed(self) -> None:
        """``recharge_on_land``: every active vehicle on the ground and disarmed gets a full
        battery (a demo's crew swapping packs between missions)."""
        f = self.fleet
        for v in self._vehicles.values():
            if (
                v.phase is VehiclePhase.ACTIVE
                and not v.armed
                and not f.airborne[v.slot]
                and f.used_j[v.slot] > 0.0
            ):
                f.used_j[v.slot] = 0.0

    def _snapshot_now(self, sysid: int) -> VehicleSnapshot:
        return self._vehicle(sysid).snapshot(self.sim_time_s)

    def _all_now(self) -> dict[int, VehicleSnapshot]:
        return {sysid: v.snapshot(self.sim_time_s) for sysid, v in self._vehicles.items()}

    # == the tick ==========================================================================
    async def _tick_loop(self) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += self.tick_s
            t0 = time.perf_counter()
            try:
                self.tick(loop.time())
            except Exception:  # one bad tick must not end the swarm; it is logged in full
                self.tick_errors += 1
                log.exception("emulator tick failed")
            self.ticks += 1
            self.tick_busy_s += time.perf_counter() - t0
            delay = next_t - loop.time()
            if delay < -self.tick_s:
                next_t = loop.time()  # far behind (a stall): skip instead of bursting
                delay = 0.0
            await asyncio.sleep(max(0.0, delay))

    def tick(self, wall_s: float) -> None:
        """Advance simulated time by the wall time since the last tick, then run timers and
        telemetry. Called by the tick task; tests may call it directly on a stopped swarm."""
        dt_wall = max(0.0, wall_s - self._last_tick_wall)
        self._last_tick_wall = wall_s
        sim_dt = dt_wall * self.speedup
        live = [
            v
            for v in self._vehicles.values()
            if v.phase in (VehiclePhase.ACTIVE, VehiclePhase.RECHARGING)
        ]
        f, cfg = self.fleet, self.config
        if sim_dt > 0 and live:
            n_steps = min(MAX_STEPS_PER_TICK, max(1, math.ceil(sim_dt / MAX_STEP_S)))
            step = sim_dt / n_steps
            for _ in range(n_steps):
                dh, dzl = f.step(cfg, dt_s=step)
                self.sim_time_s += step
                for v in live:
                    v.update(dist_h_m=dh[v.slot], dz_m=dzl[v.slot], sim_s=self.sim_time_s)
        else:
            for v in live:
                v.sim_s = self.sim_time_s
        if self.recharge_on_land:
            self._recharge_landed()
        for v in live:
            v.link.flush(wall_s, v.receive, v.sendto)
            v.timers(wall_s)
            v.telemetry(wall_s)
