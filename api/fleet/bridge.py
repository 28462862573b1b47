"""The MAVLink side of the service: :class:`BridgeFleet` (the :class:`~api.fleet.interface.Fleet` over
:mod:`mavlink_bridge`), the built-in emulator's start, and mission file export."""

from __future__ import annotations

import asyncio
import json
import logging
import time
from pathlib import Path
from typing import Any

from api.config import Settings
from api.fleet.interface import ARM_READY_TIMEOUT_S, FleetEvent, FleetEventKind, VehicleView
from sim.config import Scenario, parse_scenario

__all__ = [
    "export_mission",
    "mission_items",
    "BridgeFleet",
    "start_emulator",
    "resolve_signing",
    "generated_key_path",
    "VEHICLE_ACTIONS",
]

#: operator commands to one vehicle (``POST /vehicles/{sysid}/command``)
VEHICLE_ACTIONS = ("rtl", "land", "hold")

log = logging.getLogger(__name__)

#: simulated seconds after boot before a built-in emulator vehicle has a position and may arm
EMULATOR_ESTIMATOR_READY_S = 3.0


def mission_items(
    *,
    plan_json: dict[str, Any],
    uav_id: int,
    origin: tuple[float, float],
    scenario: Scenario,
    firmware: str,
    airborne: bool = False,
) -> list[Any]:
    """The bridge's mission items for one UAV; for a UAV already in the air the takeoff item is
    left out (it flies on from where it is)."""
    from dataclasses import replace

    from mavlink_bridge.geodesy import GeoOrigin
    from mavlink_bridge.mission import MavCmd, build_mission, first_flight_seq

    items = build_mission(
        plan_json, uav_id, origin=GeoOrigin(*origin), scenario=scenario, firmware=firmware
    )
    if airborne:
        k = first_flight_seq(firmware)
        items = items[:k] + [it for it in items[k:] if int(it.command) != MavCmd.NAV_TAKEOFF]
        items = [replace(it, seq=j, current=1 if j == 0 else 0) for j, it in enumerate(items)]
    return items


def export_mission(
    *,
    plan_json: dict[str, Any],
    uav_id: int,
    origin: tuple[float, float],
    scenario: Scenario,
    firmware: str,
    fmt: str,
) -> str:
    """One UAV's mission as a QGroundControl ``.plan`` (``fmt="plan"``) or Mission Planner
    ``.waypoints`` text."""
    from mavlink_bridge.formats import to_qgc_plan, to_waypoints

    items = mission_items(
        plan_json=plan_json, uav_id=uav_id, origin=origin, scenario=scenario, firmware=firmware
    )
    if fmt == "plan":
        return json.dumps(
            to_qgc_plan(items, firmware=firmware, cruise_speed_m_s=scenario.uav.speed_m_s), indent=2
        )
    return to_waypoints(items, firmware=firmware)


#: the key file made when signing is on and no SWARMPLAN_SIGNING_KEY_FILE is given
GENERATED_KEY_NAME = "swarmplan-mavlink.key"


def generated_key_path(settings: Settings) -> Path:
    """Where a generated signing key lives: beside a SQLite database file, else the working
    directory."""
    url = settings.database_url
    if url.startswith("sqlite:///") and not url.endswith(":memory:"):
        return Path(url[len("sqlite:///") :].split("?")[0]).parent / GENERATED_KEY_NAME
    return Path(GENERATED_KEY_NAME)


def _ensure_key_file(path: Path) -> bool:
    """Create ``path`` with a random 32-byte key (64 hex digits), mode 0600, unless it exists;
    returns whether it was made. The key is never logged."""
    import os
    import secrets

    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        mode = path.stat().st_mode & 0o077
        if mode:
            log.warning(
                "MAVLink signing key %s is readable by others (mode %o); chmod 600 it",
                path,
                path.stat().st_mode & 0o777,
            )
        return False
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return True


def resolve_signing(settings: Settings) -> Path | None:
    """The signing key file the link uses, per ``settings.mavlink_signing`` (``None``: unsigned).

    ``auto``: the configured file; without one, a generated key when the built-in emulator
    runs (both ends are ours). ``on``: the configured file, or a generated one (load it into
    the autopilots). ``off``: none. A generated key is written once (mode 0600) and reused;
    ``settings.signing_key_file`` is set to it so the built-in emulator signs with it too.
    """
    mode = settings.mavlink_signing
    if mode == "off":
        return None
    path = settings.signing_key_file
    if path is None and (mode == "on" or settings.emulate > 0):
        path = generated_key_path(settings)
        if _ensure_key_file(path):
            log.warning("MAVLink signing: generated a key in %s (mode 0600)", path)
        settings.signing_key_file = path
    return path


class BridgeFleet:
    """:class:`~api.fleet.interface.Fleet` over :class:`mavlink_bridge.link.GroundStation`.

    The ground station maps nothing to cells here (the control center does, per mission, since
    each mission has its own area); it supplies heartbeats, telemetry, transfers, commands and
    the joined/left/rejoined/finished events, which are translated into :class:`FleetEvent` s.

    Telemetry first: the ground station runs in its own thread, on its own event loop
    (:class:`~mavlink_bridge.link_thread.LinkThread`), so no HTTP load can delay its heartbeats;
    every call here is awaited across (cancelling the caller cancels it there), events come
    back on the service's loop, and reads (:meth:`vehicles`, :meth:`link_counters`) are
    lock-free snapshots of records only the link thread writes.
    """

    def __init__(self, settings: Settings) -> None:
        from mavlink_bridge.link_thread import LinkThread

        self.settings = settings
        self.description = settings.mavlink_url
        self.gs: Any = None
        self.signing_on = False
        self._events: asyncio.Queue[FleetEvent] = asyncio.Queue(maxsize=10_000)
        self._unsubscribe: Any = None
        self._link = LinkThread(name="mavlink-link")
        self._loop: asyncio.AbstractEventLoop | None = None
        #: events of the link that are not fleet events (an address refused), newest last
        self.link_events: list[dict[str, Any]] = []
        #: sysid -> (items, origin, scenario) of a ground upload whose distance from the
        #: vehicle could not be checked yet (no position estimate): checked again in :meth:`fly`
        self._unchecked: dict[int, tuple[list[Any], tuple[float, float], Scenario]] = {}

    @property
    def port(self) -> int:
        addr = self.gs.local_address if self.gs is not None else None
        if not addr:
            raise RuntimeError("the ground station is not listening")
        return int(addr[1])

    async def start(self) -> None:
        from mavlink_bridge.link import GroundStation
        from mavlink_bridge.signing import SigningConfig

        key_path = resolve_signing(self.settings)
        signing = None
        if key_path is not None:
            from sim.emulator.wire import load_signing_key

            key = load_signing_key(key_path)
            ts = Path(str(key_path) + ".timestamp")
            signing = SigningConfig(key=key, timestamp_path=ts)
        self.signing_on = signing is not None
        self._loop = asyncio.get_running_loop()
        await asyncio.to_thread(self._link.start)
        self.gs = GroundStation(
            self.settings.mavlink_url,
            heartbeat_timeout_s=self.settings.heartbeat_timeout_s,
            signing=signing,
            admit_sysids=self.settings.vehicles or None,
        )
        self._unsubscribe = self.gs.on_event(self._on_event)  # before start: no join missed
        try:
            await self._link.call(self.gs.start)
        except BaseException:
            await asyncio.to_thread(self._link.stop)
            raise
        addr = self.gs.local_address
        if addr:
            self.description = f"{self.settings.mavlink_url.split('://')[0]}://{addr[0]}:{addr[1]}"
        log.info(
            "ground station listening on %s (signing %s%s; vehicles %s)",
            self.description,
            "on, key sha256 " if signing else "off",
            signing.fingerprint if signing else "",
            self.settings.vehicles or "any",
        )
        host = addr[0] if addr else ""
        if not signing and host not in ("127.0.0.1", "::1", "localhost", ""):
            log.warning(
                "the MAVLink link listens on %s unsigned: anyone who can reach it can send "
                "heartbeats; set SWARMPLAN_SIGNING_KEY_FILE (and SWARMPLAN_VEHICLES)",
                host,
            )

    async def close(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None
        if self.gs is not None and self._link.running:
            try:
                await self._link.call(self.gs.close)
            finally:
                await asyncio.to_thread(self._link.stop)

    def _on_event(self, ev: Any) -> None:
        """In the link thread: hand the event to the service's loop."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(self._deliver, ev)
        except RuntimeError:  # the service's loop closed in between
            pass

    def _deliver(self, ev: Any) -> None:
        from mavlink_bridge.events import EventKind

        kinds = {
            EventKind.JOINED: FleetEventKind.JOINED,
            EventKind.LEFT: FleetEventKind.LEFT,
            EventKind.REJOINED: FleetEventKind.REJOINED,
            EventKind.MISSION_FINISHED: FleetEventKind.FINISHED,
        }
        kind = kinds.get(ev.kind)
        if kind is None:  # not a membership change: kept for /health and the log
            self.link_events.append(ev.to_json())
            del self.link_events[:-100]
            return
        reason = ev.reason.value if ev.reason is not None else ""
        try:
            self._events.put_nowait(
                FleetEvent(kind=kind, sysid=int(ev.sysid), reason=reason, data=dict(ev.detail))
            )
        except asyncio.QueueFull:
            log.error("fleet event queue full; dropped %s", ev)

    async def next_event(self) -> FleetEvent:
        return await self._events.get()

    def link_counters(self) -> dict[str, Any]:
        """The link's counters (whole link and per vehicle; see
        :meth:`mavlink_bridge.link.GroundStation.link_counters`) and its recent refusals."""
        if self.gs is None:
            return {"link": {}, "vehicles": {}, "events": []}
        out = self.gs.link_counters()
        out["signing"] = self.signing_on
        out["events"] = list(self.link_events[-20:])
        return out

    def vehicles(self) -> dict[int, VehicleView]:
        if self.gs is None:
            return {}
        out = {}
        for sysid in self.gs.vehicles():
            st = self.gs.vehicle_state(sysid)
            alt = st.relative_altitude_m
            est = st.position_estimated
            out[sysid] = VehicleView(
                sysid=sysid,
                lat_deg=st.lat_deg if est else None,
                lon_deg=st.lon_deg if est else None,
                relative_altitude_m=alt,
                battery_fraction=st.battery_fraction,
                mode=st.mode.value,
                armed=st.armed,
                in_air=bool(st.armed and alt is not None and alt > 1.0),
                last_heartbeat_s=st.link.heartbeat_age_s,
                healthy=bool(st.in_swarm),
                mission_current=st.mission_current_seq,
                mission_finished=st.mission_finished,
                msgs_received=st.link.msgs_received,
                msgs_lost=st.link.msgs_lost,
                ready=st.ready,
                not_ready_reason=st.not_ready_reason,
                position_estimated=est,
                heading_deg=st.heading_deg,
                reached_cells=st.cells_visited,
            )
        return out

    def _firmware(self, sysid: int) -> str:
        st = self.gs.vehicle_state(sysid)
        return st.firmware.value if st.firmware is not None else self.settings.firmware.value

    async def upload(
        self,
        sysid: int,
        *,
        plan_json: dict[str, Any],
        uav_id: int,
        origin: tuple[float, float],
        scenario: Scenario,
        airborne: bool,
    ) -> int:
        items = mission_items(
            plan_json=plan_json,
            uav_id=uav_id,
            origin=origin,
            scenario=scenario,
            firmware=self._firmware(sysid),
            airborne=airborne,
        )
        checked = self._check_safety(sysid, items, origin=origin, scenario=scenario)
        self._unchecked.pop(sysid, None)
        if not checked and not airborne:
            self._unchecked[sysid] = (items, origin, scenario)
        from mavlink_bridge.geodesy import GeoOrigin
        from mavlink_bridge.mission import waypoint_cells

        # which cell each waypoint is: a MISSION_ITEM_REACHED is then a visit of it
        # (VehicleView.reached_cells, api.mission.run.MissionRun.observe)
        cells = waypoint_cells(items, origin=GeoOrigin(*origin), scenario=scenario)
        if airborne:
            # held first: no item numbers acted on
            await self._link.call(self.gs.upload_replan, sysid, items, cells=cells)
        else:
            if self.settings.upload_fence:
                await self._upload_fence(sysid, origin=origin, scenario=scenario)
            await self._link.call(self.gs.upload_mission, sysid, items, cells=cells)
        return len(items)

    def _check_safety(
        self, sysid: int, items: list[Any], *, origin: tuple[float, float], scenario: Scenario
    ) -> bool:
        """Every flown item inside the area's fence plus ``fence_margin_m`` and within
        ``max_distance_from_home_m`` of the vehicle (its position where it has an estimate: the
        home on the ground), else :class:`~mavlink_bridge.errors.UnsafeMissionError` naming the
        items -- before anything is sent. Returns whether the distance could be checked (a
        vehicle without a position estimate yet: the fence only, and :meth:`fly` checks the
        distance again before it arms)."""
        from mavlink_bridge.geodesy import GeoOrigin
        from mavlink_bridge.safety import check_mission_safety

        st = self.gs.vehicle_state(sysid)
        here = (
            (st.lat_deg, st.lon_deg) if st.position_estimated and st.lat_deg is not None else None
        )
        check_mission_safety(
            items,
            scenario=scenario,
            home_lat_lon=here,
            origin=GeoOrigin(*origin),
            margin_m=self.settings.fence_margin_m,
            max_distance_from_home_m=self.settings.max_distance_from_home_m,
            sysid=sysid,
        )
        return here is not None

    async def _upload_fence(
        self, sysid: int, *, origin: tuple[float, float], scenario: Scenario
    ) -> None:
        """The area as an inclusion polygon (MAV_MISSION_TYPE_FENCE). A vehicle that refuses
        fences keeps flying its mission (the pre-upload check is the first line); logged."""
        from mavlink_bridge.errors import MissionResultError
        from mavlink_bridge.geodesy import GeoOrigin
        from mavlink_bridge.mission import MissionType
        from mavlink_bridge.safety import fence_items
        from sim.geo import area_ring_lonlat

        items = fence_items(area_ring_lonlat(scenario, GeoOrigin(*origin)))
        try:
            await self._link.call(
                self.gs.upload_mission, sysid, items, mission_type=MissionType.FENCE
            )
        except MissionResultError as err:
            log.warning("vehicle %d refused the area's fence: %s", sysid, err)

    async def fly(self, sysid: int, *, airborne: bool) -> None:
        if airborne:
            # MISSION_START alone: ArduCopter goes on from its old item
            await self._link.call(self.gs.fly_replanned, sysid)
        else:
            await self._check_before_arming(sysid)
            await self._link.call(self.gs.fly_mission, sysid, ready_timeout_s=ARM_READY_TIMEOUT_S)

    async def _check_before_arming(self, sysid: int) -> None:
        """A mission uploaded before the vehicle had a position estimate was checked against the
        fence only: wait for the estimate (at most ``ARM_READY_TIMEOUT_S``; no autopilot arms for
        a mission without one), then check its distance from the vehicle. An unsafe mission is
        cleared from the vehicle and :class:`~mavlink_bridge.errors.UnsafeMissionError` raised;
        no estimate in time raises :class:`~mavlink_bridge.errors.NotReadyError`. Nothing is
        armed in either case."""
        pending = self._unchecked.pop(sysid, None)
        if pending is None:
            return
        items, origin, scenario = pending
        t0 = time.monotonic()
        while not self.gs.vehicle_state(sysid).position_estimated:
            if time.monotonic() - t0 > ARM_READY_TIMEOUT_S:
                from mavlink_bridge.errors import NotReadyError

                raise NotReadyError(
                    f"vehicle {sysid}: no position estimate after {ARM_READY_TIMEOUT_S:g} s, so "
                    "its mission cannot be checked against where it is; not armed",
                    sysid=sysid,
                    reason="no position estimate",
                    elapsed_s=time.monotonic() - t0,
                )
            await asyncio.sleep(0.1)
        try:
            self._check_safety(sysid, items, origin=origin, scenario=scenario)
        except Exception:
            # never leave an unsafe mission on the autopilot (a switch to AUTO would fly it)
            await self._link.call(self.gs.clear_mission, sysid)
            raise

    async def return_to_launch(self, sysid: int) -> None:
        await self._link.call(self.gs.return_to_launch, sysid)

    async def return_all(self, sysids: list[int], *, timeout_s: float = 10.0) -> dict[int, Any]:
        """RTL to every vehicle in ``sysids`` at once; each one's acknowledged outcome
        (:class:`~mavlink_bridge.operations.CommandOutcome`: ``.confirmed``, ``.kind``,
        ``.detail``, ``.to_json()``), by sysid -- abort reports which vehicles did not confirm."""
        if self.gs is None:
            from mavlink_bridge.operations import CommandOutcome, OutcomeKind

            return {s: CommandOutcome(s, OutcomeKind.NOT_ON_LINK, "no link") for s in sysids}
        result: dict[int, Any] = await self._link.call(
            self.gs.return_all, sysids, timeout_s=timeout_s
        )
        return result

    async def command(self, sysid: int, action: str) -> None:
        """An operator's command through the ground station's command functions: ``rtl``
        (NAV_RETURN_TO_LAUNCH), ``land`` (NAV_LAND) or ``hold`` (DO_SET_MODE to PX4 AUTO.LOITER /
        ArduCopter LOITER). Returns once the vehicle's COMMAND_ACK says ACCEPTED; raises
        :class:`~mavlink_bridge.errors.CommandDeniedError` for any other result and
        :class:`~mavlink_bridge.errors.CommandTimeoutError` when no ack comes."""
        from mavlink_bridge.modes import FlightMode

        if action == "rtl":
            await self._link.call(self.gs.return_to_launch, sysid)
        elif action == "land":
            await self._link.call(self.gs.land, sysid)
        elif action == "hold":
            await self._link.call(self.gs.set_mode, sysid, FlightMode.HOLD)
        else:
            raise ValueError(f"action: {action!r} is not one of {', '.join(VEHICLE_ACTIONS)}")

    async def download(self, sysid: int) -> list[tuple[float, float, float]]:
        from mavlink_bridge.mission import MavFrame

        items = await self._link.call(self.gs.download_mission, sysid)
        return [
            (it.lat_deg, it.lon_deg, float(it.z))
            for it in items
            if it.has_position and int(it.frame) != MavFrame.GLOBAL  # not home (AMSL)
        ]


async def start_emulator(settings: Settings, *, gcs_port: int) -> Any:
    """The built-in emulator with ``settings.emulate`` vehicles, sending to our ground station
    on loopback (it runs in its own thread; ``stop()`` ends it)."""
    try:
        from sim.emulator import EmulatorSwarm
    except ImportError:  # the package's __init__ has not landed yet
        from sim.emulator.swarm import EmulatorSwarm

    # the key the ground station uses (BridgeFleet.start resolved it: generated when needed)
    key = settings.signing_key() if settings.mavlink_signing != "off" else None
    emu = EmulatorSwarm(
        settings.emulate,
        base_port=0,
        gcs_host="127.0.0.1",
        gcs_port=gcs_port,
        home_lat_lon=(settings.home_lat, settings.home_lon),
        speedup=settings.emulator_speedup,
        scenario=_launch_layout(settings.emulate),
        signing_key=key,
        telemetry_hz=settings.emulator_telemetry_hz,
        recharge_s=settings.emulator_recharge_s,
        recharge_on_land=settings.emulator_recharge_on_land,
        firmware=settings.firmware.value,
        kinematics=settings.kinematics,
        estimator_ready_s=EMULATOR_ESTIMATOR_READY_S,
    )
    await asyncio.to_thread(emu.start)
    log.info(
        "built-in emulator: %d vehicles, speedup %g, ports %s",
        settings.emulate,
        settings.emulator_speedup,
        list(getattr(emu, "ports", [])),
    )
    return emu


def _launch_layout(n: int) -> Scenario:
    """Where the built-in emulator's vehicles stand: the launch cells (south row first, west to
    east) of a square grid of the paper's 88 m cells anchored at the service's home, with a
    distinct cell for each of the ``n`` vehicles (the paper's 5 x 5 area up to 8 vehicles).
    Before, vehicles past the paper's 8 launch cells shared the first ones' spots, and a mission
    then planned them from a cell they were not in (flown energy above the plan's)."""
    import math

    if n <= 8:
        return Scenario()
    side = max(5, math.ceil(math.sqrt(min(n, 64))))
    return parse_scenario(
        {
            "area": {"width_m": side * 88.0, "height_m": side * 88.0},
            "grid": {"rows": side, "cols": side},
            "strategic": [],
            "uav": {"count": min(n, 64), "max_count": min(n, 64)},
        }
    )
