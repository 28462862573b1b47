"""One emulated quadrotor: dispatch, the mode machine, the mission sequencer and failsafes.

Positions, targets, speeds and energy of all vehicles live in one :class:`Fleet` of numpy
arrays that the swarm steps in one call (:func:`sim.emulator.kinematics.step_toward`); each
:class:`Vehicle` owns one row (``slot``) and the discrete logic around it: modes, the mission
sequencer, failsafes, MAVLink in and out. Its other parts: the command handlers
(:mod:`sim.emulator.commands`), the telemetry builders (:mod:`sim.emulator.telemetry`) and the
mission protocol (:mod:`sim.emulator.mission`).

Clocks: ``sim_s`` is simulated time (scaled by ``speedup``) and drives flight, hold times,
energy and recharging; ``wall_s`` is the event loop's monotonic clock and drives telemetry
rates and every protocol timer (mission transfers, GCS-loss failsafe, link faults).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.commands import COMMANDS
from sim.emulator.faults import LinkImpairment
from sim.emulator.firmware import Personality, personality
from sim.emulator.kinematics import geodetic_to_local, local_to_geodetic
from sim.emulator.mission import NAV_COMMANDS, MissionProtocol
from sim.emulator.telemetry import DEFAULT_STREAM_RATES_HZ, STREAMS, mission_current
from sim.emulator.types import (
    FlightMode,
    LandedState,
    LinkCounters,
    MissionEndAction,
    MissionItem,
    VehiclePhase,
    VehicleSnapshot,
)
from sim.emulator.wire import SigningState, parse_datagram, signing_timestamp_now

__all__ = ["VehicleConfig", "Fleet", "Vehicle", "DEFAULT_STREAM_RATES_HZ"]

log = logging.getLogger(__name__)
M = mavlink

Addr = tuple[str, int]

_ALT_ACCEPT_M = 1.0
_TOUCHDOWN_M = 0.05
_MAX_PEERS = 8


@dataclass(frozen=True)
class VehicleConfig:
    """Behaviour shared by every vehicle of a swarm (the scenario supplies the model values).

    :param speed_m_s: horizontal cruise speed, the paper's V.
    :param vertical_speed_m_s: climb and descent speed.
    :param p_oper_w: operating power while airborne (eq. 12).
    :param p_comm_w: communication power while collecting, i.e. holding at a waypoint (eq. 12).
    :param battery_j: usable battery energy.
    :param low_battery_fraction: below this share the vehicle returns to launch and, once
        landed, leaves the swarm.
    :param takeoff_alt_m: altitude of a takeoff without one (NAV_TAKEOFF with p7 NaN).
    :param rtl_alt_m: minimum altitude of the return leg of RTL.
    :param acceptance_radius_m: waypoint acceptance radius when NAV_WAYPOINT p2 is 0.
    :param gcs_timeout_s: GCS heartbeat loss this long (wall) triggers RTL; ``None`` disables.
    :param recharge_s: simulated time a vehicle that left with a low battery needs before it
        rejoins with a full one; ``None``: it never comes back.
    :param recharge_silent: off the link while recharging (a battery swap reboots it); False
        keeps heartbeats going and refuses to arm until charged.
    :param mission_end_action: what to do after the last mission item; ``None``: what the
        firmware does (PX4 loiters, ArduCopter hovers in AUTO).
    :param firmware: the personality, ``px4`` or ``ardupilot`` (:mod:`sim.emulator.firmware`).
    :param kinematics: ``point`` (the paper's model: constant speeds, no acceleration) or
        ``firmware``: the personality's default cruise speed, acceleration, climb rate and
        acceptance radius, accelerating and stopping at every waypoint
        (:func:`sim.emulator.kinematics.step_with_accel`).
    :param estimator_ready_s: simulated seconds after boot before the position estimate is
        ready: arming is refused, SYS_STATUS reports the pre-arm check failing and GPS_RAW_INT
        no fix until then (0: ready at once).
    :param home_amsl_m: home altitude above mean sea level (AMSL altitudes = this + relative).
    :param stream_rates_hz: telemetry rates by message id (wall Hz; 0 disables).
    :param mission_item_timeout_s: re-request a mission item after this long (wall).
    :param mission_max_retries: cancel a stalled upload after this many re-requests.
    :param legacy_mission_requests: request items with MISSION_REQUEST instead of _INT.
    """

    speed_m_s: float = 10.0
    vertical_speed_m_s: float = 3.0
    p_oper_w: float = 300.0
    p_comm_w: float = 5.0
    battery_j: float = 360_000.0
    low_battery_fraction: float = 0.2
    takeoff_alt_m: float = 10.0
    rtl_alt_m: float = 30.0
    acceptance_radius_m: float = 2.0
    gcs_timeout_s: float | None = 10.0
    recharge_s: float | None = 60.0
    recharge_silent: bool = True
    mission_end_action: MissionEndAction | None = None
    firmware: str = "px4"
    estimator_ready_s: float = 0.0
    kinematics: str = "point"
    home_amsl_m: float = 0.0
    stream_rates_hz: dict[int, float] = field(default_factory=lambda: dict(DEFAULT_STREAM_RATES_HZ))
    mission_item_timeout_s: float = 0.5
    mission_max_retries: int = 5
    legacy_mission_requests: bool = False


class Fleet:
    """Numpy state of all vehicle slots; rows grow when vehicles join.

    ``pos_m``/``target_m`` ``(n, 3)`` [east, north, up] in the swarm's local frame;
    ``h_speed_m_s``/``v_speed_m_s`` ``(n,)`` cruise and climb speeds; ``speed_h_m_s`` ``(n,)``
    the horizontal speed now and ``accel_m_s2`` ``(n,)`` the acceleration limit (inf: none); ``moving``, ``airborne``, ``collecting`` ``(n,)``
    masks; ``used_j`` ``(n,)`` energy spent from the current battery.
    """

    def __init__(self, capacity: int = 0) -> None:
        self.pos_m = np.zeros((capacity, 3))
        self.target_m = np.zeros((capacity, 3))
        self.h_speed_m_s = np.zeros(capacity)
        self.v_speed_m_s = np.zeros(capacity)
        self.speed_h_m_s = np.zeros(capacity)
        self.accel_m_s2 = np.full(capacity, np.inf)
        self.moving = np.zeros(capacity, dtype=bool)
        self.airborne = np.zeros(capacity, dtype=bool)
        self.collecting = np.zeros(capacity, dtype=bool)
        self.used_j = np.zeros(capacity)

    def __len__(self) -> int:
        return len(self.used_j)

    def add_slot(self) -> int:
        def grow(a: NDArray) -> NDArray:
            pad = np.zeros((1,) + a.shape[1:], dtype=a.dtype)
            return np.concatenate([a, pad])

        for name in (
            "pos_m",
            "target_m",
            "h_speed_m_s",
            "v_speed_m_s",
            "speed_h_m_s",
            "accel_m_s2",
            "moving",
            "airborne",
            "collecting",
            "used_j",
        ):
            setattr(self, name, grow(getattr(self, name)))
        return len(self) - 1


class _Nav(Enum):
    IDLE = "idle"
    GOTO = "goto"  # flying to the active item
    HOLD = "hold"  # at the item, waiting out its hold time
    DESCEND = "descend"  # landing part of a NAV_LAND item


class _RtlStage(Enum):
    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"


class Vehicle:
    """One vehicle. All methods run on the swarm's event loop thread.

    :param sysid: MAVLink system id (component 1, the autopilot).
    :param slot: row in ``fleet``.
    :param home_m: home position [east, north] in the swarm frame.
    :param origin: (lat, lon) of the swarm frame's origin.
    :param sendto: ``sendto(data, addr)`` of the vehicle's UDP socket.
    :param gcs_addr: where telemetry goes even before any ground station has spoken.
    :param on_stream_period: told the period of a stream a ground station asked for (the swarm
        speeds its tick up so that the stream can be met).
    """

    def __init__(
        self,
        *,
        sysid: int,
        slot: int,
        port: int,
        fleet: Fleet,
        config: VehicleConfig,
        home_m: tuple[float, float],
        origin: tuple[float, float],
        rng: np.random.Generator,
        signing_key: bytes | None,
        gcs_addr: Addr | None,
        sendto: Callable[[bytes, Addr], None],
        wall_s: float,
        sim_s: float,
        on_stream_period: Callable[[float], None] | None = None,
    ) -> None:
        self.sysid = sysid
        self.on_stream_period = on_stream_period
        self.slot = slot
        self.port = port
        self.fleet = fleet
        self.cfg = config
        self.origin = origin
        self.home_m = np.array([home_m[0], home_m[1], 0.0])
        lat, lon = local_to_geodetic(
            home_m[0], home_m[1], origin_lat_deg=origin[0], origin_lon_deg=origin[1]
        )
        self.home_lat_deg, self.home_lon_deg = float(lat), float(lon)
        self.gcs_addr = gcs_addr
        self.sendto = sendto
        self.counters = LinkCounters()
        self.link = LinkImpairment(rng)
        self._rng = rng

        self.enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=M.MAV_COMP_ID_AUTOPILOT1)
        self.dec = mavlink.MAVLink(None)
        self.signing: SigningState | None = None
        if signing_key is not None:
            self.signing = SigningState(key=signing_key)
            self.enc.signing.secret_key = signing_key
            self.enc.signing.sign_outgoing = True
            self.enc.signing.link_id = 0
            self.enc.signing.timestamp = signing_timestamp_now()

        self.fw: Personality = personality(config.firmware)
        if config.kinematics == "firmware":
            config = dataclasses.replace(
                config,
                speed_m_s=self.fw.cruise_m_s,
                vertical_speed_m_s=self.fw.climb_m_s,
                acceptance_radius_m=self.fw.acceptance_radius_m,
            )
            self.cfg = config
        self.accel_m_s2 = self.fw.accel_m_s2 if config.kinematics == "firmware" else math.inf
        self.mission = MissionProtocol(
            send=self.send,
            encoder=self.enc,
            on_mission_changed=self._mission_changed,
            on_set_current=self.set_current,
            item_timeout_s=config.mission_item_timeout_s,
            max_retries=config.mission_max_retries,
            legacy_requests=config.legacy_mission_requests or self.fw.legacy_mission_requests,
        )
        self.peers: dict[Addr, float] = {}
        self.phase = VehiclePhase.ACTIVE
        self.params = _default_params(config, sysid, self.accel_m_s2)
        self._boot(wall_s=wall_s, sim_s=sim_s)
        f = fleet
        f.pos_m[slot] = self.home_m
        f.target_m[slot] = self.home_m
        f.used_j[slot] = 0.0

    # == lifecycle =========================================================================
    def _boot(self, *, wall_s: float, sim_s: float) -> None:
        """Power-on state (also after a battery swap)."""
        self.boot_sim_s = sim_s
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed_state = LandedState.ON_GROUND
        self.current_seq = 0
        self.reached: list[int] = []
        self.mission_finished = False
        self._nav = _Nav.IDLE
        self._hold_until_s = 0.0
        self._item: MissionItem | None = None
        self._jumps_left: dict[int, int] = {}
        self._rtl_stage = _RtlStage.CLIMB
        self.low_battery_rtl = False
        self.recharge_until_s: float | None = None
        self.gcs_seen = False
        self.gcs_last_wall_s = wall_s
        self.gcs_lost = False
        self.streams: dict[int, tuple[float, float]] = {}
        for msgid, hz in self.cfg.stream_rates_hz.items():
            if hz > 0:
                # spread vehicles over the period so their packets do not all leave at once
                self.streams[msgid] = (1.0 / hz, wall_s + float(self._rng.random()) / hz)
        self.cruise_m_s = self.params["MPC_XY_CRUISE"]
        f = self.fleet
        f.h_speed_m_s[self.slot] = self.cruise_m_s
        f.v_speed_m_s[self.slot] = self.cfg.vertical_speed_m_s
        f.speed_h_m_s[self.slot] = 0.0
        f.accel_m_s2[self.slot] = self.accel_m_s2
        f.moving[self.slot] = False
        f.airborne[self.slot] = False
        f.collecting[self.slot] = False

    @property
    def on_link(self) -> bool:
        if self.phase is VehiclePhase.ACTIVE:
            return True
        return self.phase is VehiclePhase.RECHARGING and not self.cfg.recharge_silent

    @property
    def battery_fraction(self) -> float:
        return max(0.0, 1.0 - float(self.fleet.used_j[self.slot]) / self.cfg.battery_j)

    # == signing state across restarts ===================================================
    def signing_record(self) -> dict:
        """Signing timestamps to persist (never the key)."""
        if self.signing is None:
            return {}
        return {
            "tx": max(self.enc.signing.timestamp, self.signing.timestamp),
            "streams": [[*k, t] for k, t in self.signing.streams.items()],
        }

    def restore_signing(self, record: dict) -> None:
        if self.signing is None or not record:
            return
        tx = int(record.get("tx", 0))
        self.enc.signing.timestamp = max(self.enc.signing.timestamp, tx + 1)
        self.signing.timestamp = max(self.signing.timestamp, tx)
        for link_id, sysid, compid, stamp in record.get("streams", []):
            self.signing.streams[(int(link_id), int(sysid), int(compid))] = int(stamp)

    # == sending ===========================================================================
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

    now_wall_s = 0.0
    takeoff_alt_m = 10.0

    def _down(self, buf: bytes, addr: Addr, now: float) -> None:
        if not self.link.downlink((buf, addr), now, self.sendto):
            self.counters.fault_dropped_tx += 1

    def statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self.send(self.enc.statustext_encode(severity, text.encode("ascii", "replace")[:50]))

    # == receiving =========================================================================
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
        if addr not in self.peers and len(self.peers) >= _MAX_PEERS:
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

    # -- message handlers ------------------------------------------------------------------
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
        if self.fw.autopilot == M.MAV_AUTOPILOT_PX4:
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            mode = self.fw.mode_of(main, sub)
        else:
            mode = self.fw.mode_of(msg.custom_mode)
        if mode is not None:
            self.request_mode(mode)

    # Parameters are stored under PX4's names in PX4's units (``self.params``); on the wire
    # each personality shows its own names and units (:attr:`Personality.param_names`).
    def _wire_names(self) -> list[str]:
        return [self.fw.wire_param(k)[0] for k in self.params if self.fw.wire_param(k)[0]]

    def _internal_name(self, wire: str) -> str | None:
        for k in self.params:
            if self.fw.wire_param(k)[0] == wire:
                return k
        return None

    def _on_param_request_list(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        names = self._wire_names()
        for i, name in enumerate(names):
            self._send_param(name, i, len(names))

    def _on_param_request_read(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        names = self._wire_names()
        pid = (
            msg.param_id.decode("ascii", "replace")
            if isinstance(msg.param_id, bytes)
            else str(msg.param_id)
        )
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index], msg.param_index, len(names))
        elif pid in names:
            self._send_param(pid, names.index(pid), len(names))

    def _on_param_set(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        pid = (
            msg.param_id.decode("ascii", "replace")
            if isinstance(msg.param_id, bytes)
            else str(msg.param_id)
        )
        key = self._internal_name(pid)
        if key is not None and math.isfinite(msg.param_value):
            value = float(msg.param_value) / self.fw.wire_param(key)[1]
            self.params[key] = value
            if key == "MPC_XY_CRUISE" and value > 0:
                self.cruise_m_s = value
                if self.landed_state is not LandedState.TAKEOFF:
                    self.fleet.h_speed_m_s[self.slot] = self.cruise_m_s
            names = self._wire_names()
            self._send_param(pid, names.index(pid), len(names))

    def _send_param(self, wire: str, index: int, count: int) -> None:
        key = self._internal_name(wire)
        assert key is not None
        value = self.params[key] * self.fw.wire_param(key)[1]
        self.send(
            self.enc.param_value_encode(
                wire.encode("ascii"), value, M.MAV_PARAM_TYPE_REAL32, count, index
            )
        )

    # -- commands --------------------------------------------------------------------------
    def _command(
        self, msg: mavlink.MAVLink_message, command: int, p: tuple, *, frame: int | None
    ) -> None:
        handler = COMMANDS.get(command)
        if handler is None:
            result: int | tuple = M.MAV_RESULT_UNSUPPORTED
        else:
            try:
                result = handler(self, p, frame)
            except (ValueError, OverflowError):  # int(NaN), int(inf): a parameter out of range
                log.info("vehicle %d: command %d with bad parameters %s", self.sysid, command, p)
                result = M.MAV_RESULT_DENIED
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

    @property
    def estimator_ready(self) -> bool:
        """Whether the position estimate is ready (``estimator_ready_s`` after boot)."""
        return self.sim_s - self.boot_sim_s >= self.cfg.estimator_ready_s

    def arm(self) -> int:
        if not self.armed and not self.estimator_ready:
            self.statustext(self.fw.not_ready_text, M.MAV_SEVERITY_CRITICAL)
            return self.fw.not_ready_result
        if self.phase is not VehiclePhase.ACTIVE:
            self.statustext("Arming denied: battery charging", M.MAV_SEVERITY_WARNING)
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if self.battery_fraction <= self.cfg.low_battery_fraction:
            self.statustext("Arming denied: battery low", M.MAV_SEVERITY_WARNING)
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        if not self.armed:
            self.armed = True
            self.fleet.moving[self.slot] = True
            self.fleet.target_m[self.slot] = self.fleet.pos_m[self.slot]
            self.enter_mode(self.mode)
        return M.MAV_RESULT_ACCEPTED

    def disarm(self) -> None:
        self.armed = False
        f, s = self.fleet, self.slot
        f.moving[s] = False
        f.collecting[s] = False
        if self.landed_state is not LandedState.ON_GROUND:  # forced disarm in the air: it falls
            f.pos_m[s, 2] = 0.0
            self.touchdown()

    def request_mode(self, mode: FlightMode) -> int:
        if mode is FlightMode.MISSION and not self.mission.mission:
            return M.MAV_RESULT_DENIED
        if mode is FlightMode.MISSION and self.mission_finished:
            self.set_current(0)
        if mode is FlightMode.TAKEOFF:
            self.takeoff_alt_m = float(self.params["MIS_TAKEOFF_ALT"])
        self.enter_mode(mode)
        return M.MAV_RESULT_ACCEPTED

    # == modes and mission sequencing ======================================================
    def enter_mode(self, mode: FlightMode) -> None:
        changed = mode is not self.mode
        self.mode = mode
        f, s = self.fleet, self.slot
        f.collecting[s] = False
        pos = f.pos_m[s]
        if not self.armed:
            return
        if mode in (FlightMode.HOLD, FlightMode.GUIDED):
            f.target_m[s] = pos
            if self.landed_state is not LandedState.ON_GROUND:
                self.landed_state = LandedState.IN_AIR
        elif mode is FlightMode.TAKEOFF:
            f.target_m[s] = (pos[0], pos[1], max(pos[2], self.takeoff_alt_m))
            if self.landed_state is LandedState.ON_GROUND:
                self.landed_state = LandedState.TAKEOFF
        elif mode is FlightMode.LAND:
            f.target_m[s] = (pos[0], pos[1], 0.0)
            if self.landed_state is not LandedState.ON_GROUND:
                self.landed_state = LandedState.LANDING
        elif mode is FlightMode.RTL:
            if self.landed_state is LandedState.ON_GROUND:
                self.touchdown()  # RTL on the ground: already home, disarm (and leave if low)
                return
            self._rtl_stage = _RtlStage.CLIMB
            f.target_m[s] = (pos[0], pos[1], max(pos[2], self.params["RTL_RETURN_ALT"]))
            f.h_speed_m_s[s] = self.params["MPC_XY_CRUISE"]
        elif mode is FlightMode.MISSION:
            self._nav = _Nav.IDLE
            self._item = None
            self._begin_item(self.current_seq)
        if changed:
            log.debug("vehicle %d: mode %s", self.sysid, mode.name)

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: fly from ``seq`` (ArduCopter: seq 0
        is home, so 0 means its first item); restarts a finished mission flown in AUTO."""
        n = len(self.mission.mission)
        if not 0 <= seq < n:
            return False
        if seq < self.fw.first_seq < n:
            seq = self.fw.first_seq
        self.current_seq = seq
        self.mission_finished = False
        if seq == 0:
            self.reached.clear()
            self._jumps_left.clear()
        if self.mode is FlightMode.MISSION and self.armed:
            self._begin_item(seq)
        self.send_mission_current()
        return True

    def _mission_changed(self) -> None:
        if (
            self.fw.keeps_index_on_mission_change
            and self.mode is FlightMode.MISSION
            and self.armed
            and not self.mission_finished
        ):
            # ArduCopter: re-read the command at the current index of the new mission; the
            # items before it are never flown (set the current item to fly them)
            self.statustext("Auto mission changed, restarted command")
            self._jumps_left.clear()
            self._item = None
            self._nav = _Nav.IDLE
            self._begin_item(self.current_seq)
            return
        self.current_seq = 0
        self.reached.clear()
        self._jumps_left.clear()
        self.mission_finished = False
        self._item = None
        self._nav = _Nav.IDLE
        if self.mode is FlightMode.MISSION and self.armed:
            if self.mission.mission:
                self._begin_item(0)
            else:
                self.enter_mode(FlightMode.HOLD)
        self.send_mission_current()

    def _item_target(self, it: MissionItem) -> NDArray[np.float64]:
        pos = self.fleet.pos_m[self.slot]
        if it.x == 0 and it.y == 0 and it.command in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND):
            e, n = pos[0], pos[1]
        else:
            e, n = geodetic_to_local(
                it.x * 1e-7,
                it.y * 1e-7,
                origin_lat_deg=self.origin[0],
                origin_lon_deg=self.origin[1],
            )
        z = it.z
        if it.frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            z = it.z - self.cfg.home_amsl_m
        return np.array([float(e), float(n), max(0.0, float(z))])

    def _begin_item(self, seq: int) -> None:
        """Make ``seq`` the active item: step over non-navigation items, start flying the next
        navigation item, or finish the mission."""
        items = self.mission.mission
        f, s = self.fleet, self.slot
        seq = max(seq, self.fw.first_seq)
        for _ in range(len(items) + 1):  # bounded: DO_JUMP cannot loop us here forever
            if seq >= len(items):
                self._finish_mission()
                return
            it = items[seq]
            if it.command in NAV_COMMANDS:
                break
            self._reach(seq)
            if it.command == M.MAV_CMD_DO_JUMP:
                left = self._jumps_left.setdefault(seq, int(it.param2))
                if left != 0:
                    self._jumps_left[seq] = left - 1 if left > 0 else left
                    seq = int(it.param1)
                    continue
            elif it.command == M.MAV_CMD_DO_CHANGE_SPEED and it.param2 > 0:
                self.cruise_m_s = it.param2
                f.h_speed_m_s[s] = it.param2
            seq += 1
        else:
            self._finish_mission()
            return
        self.current_seq = seq
        self._item = it
        self.send_mission_current()
        if it.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._reach(seq)
            self.mission_finished = seq == len(items) - 1
            self.enter_mode(FlightMode.RTL)
            return
        target = self._item_target(it)
        if it.command == M.MAV_CMD_NAV_TAKEOFF:
            target[2] = max(target[2], 1.0)
            if self.landed_state is LandedState.ON_GROUND:
                target[:2] = f.pos_m[s, :2]
        elif it.command == M.MAV_CMD_NAV_LAND:
            target[2] = max(f.pos_m[s, 2], 1.0)  # fly there first, then descend
        if self.landed_state is LandedState.ON_GROUND and target[2] > 0:
            self.landed_state = LandedState.TAKEOFF
        f.target_m[s] = target
        self._nav = _Nav.GOTO

    def _reach(self, seq: int) -> None:
        self.reached.append(seq)
        self.send(self.enc.mission_item_reached_encode(seq))

    def _finish_mission(self) -> None:
        self.mission_finished = True
        self._nav = _Nav.IDLE
        self._item = None
        self.current_seq = max(0, len(self.mission.mission) - 1)
        self.send_mission_current()
        self.statustext("Mission finished")
        action = self.cfg.mission_end_action or self.fw.mission_end
        if self.landed_state is LandedState.ON_GROUND:
            self.enter_mode(FlightMode.HOLD)
        elif action is MissionEndAction.HOLD and self.fw.hovers_in_auto:
            self.fleet.target_m[self.slot] = self.fleet.pos_m[self.slot]  # hovers, still in AUTO
        elif action is MissionEndAction.RTL:
            self.enter_mode(FlightMode.RTL)
        elif action is MissionEndAction.LAND:
            self.enter_mode(FlightMode.LAND)
        else:
            self.enter_mode(FlightMode.HOLD)

    # == physics-side update (simulated time) ==============================================
    def update(self, *, dist_h_m: float, dz_m: float, sim_s: float) -> None:
        """Discrete logic after one kinematic step. ``dist_h_m``/``dz_m``: distance left to the
        target (horizontal; vertical, target minus position)."""
        self.sim_s = sim_s
        f, s = self.fleet, self.slot
        if self.phase is VehiclePhase.RECHARGING:
            until = self.recharge_until_s
            if until is not None and sim_s >= until:
                self._rejoin(sim_s)
            elif until is not None and self.cfg.recharge_s:
                # on the link while charging: the battery fills linearly
                f.used_j[s] = self._used_at_leave_j * max(0.0, until - sim_s) / self.cfg.recharge_s
            return
        if self.phase is not VehiclePhase.ACTIVE:
            return
        if not self.armed:
            if (
                self.landed_state is LandedState.ON_GROUND
                and self.battery_fraction < self.cfg.low_battery_fraction
                and not self.low_battery_rtl
            ):
                # a low battery on the ground needs no flight home: leave to recharge at once
                self.low_battery_rtl = True
                self.statustext("Low battery on the ground: recharging", M.MAV_SEVERITY_CRITICAL)
                self._leave()
            return
        z = f.pos_m[s, 2]
        ls = self.landed_state
        if ls is LandedState.TAKEOFF:
            f.h_speed_m_s[s] = 0.0 if z < min(2.0, f.target_m[s, 2] - 0.5) else self.cruise_m_s
            if z >= 0.5:
                f.airborne[s] = True
            if z >= 2.0 or abs(dz_m) < _ALT_ACCEPT_M:
                self.landed_state = LandedState.IN_AIR
        elif ls is not LandedState.ON_GROUND:
            f.airborne[s] = True
        self._battery_failsafe()
        mode = self.mode
        if mode is FlightMode.TAKEOFF:
            if abs(dz_m) < 0.3 and dist_h_m < 0.5:
                self.landed_state = LandedState.IN_AIR
                self.enter_mode(FlightMode.HOLD)
        elif mode is FlightMode.LAND:
            if z <= _TOUCHDOWN_M:
                self.touchdown()
        elif mode is FlightMode.RTL:
            self._rtl_step(dist_h_m, dz_m, z)
        elif mode is FlightMode.MISSION:
            self._mission_step(dist_h_m, dz_m, z, sim_s)

    def _rtl_step(self, dist_h_m: float, dz_m: float, z: float) -> None:
        f, s = self.fleet, self.slot
        if self._rtl_stage is _RtlStage.CLIMB and abs(dz_m) < _ALT_ACCEPT_M:
            self._rtl_stage = _RtlStage.RETURN
            f.target_m[s] = (self.home_m[0], self.home_m[1], z)
        elif self._rtl_stage is _RtlStage.RETURN and dist_h_m < 0.5 and abs(dz_m) < _ALT_ACCEPT_M:
            self._rtl_stage = _RtlStage.DESCEND
            self.landed_state = LandedState.LANDING
            f.target_m[s] = self.home_m
        elif self._rtl_stage is _RtlStage.DESCEND and z <= _TOUCHDOWN_M:
            self.touchdown()

    def _mission_step(self, dist_h_m: float, dz_m: float, z: float, sim_s: float) -> None:
        it = self._item
        if it is None:
            return
        f, s = self.fleet, self.slot
        if self._nav is _Nav.GOTO:
            radius = self.params["NAV_ACC_RAD"]
            if it.command == M.MAV_CMD_NAV_WAYPOINT and it.param2 > 0:
                radius = it.param2
            if dist_h_m <= radius and abs(dz_m) <= _ALT_ACCEPT_M:
                if it.command == M.MAV_CMD_NAV_LAND:
                    self._nav = _Nav.DESCEND
                    self.landed_state = LandedState.LANDING
                    f.target_m[s, 2] = 0.0
                    return
                self._reach(it.seq)
                hold = 0.0
                if it.command in (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME):
                    hold = max(0.0, it.param1)
                elif it.command == M.MAV_CMD_NAV_LOITER_UNLIM:
                    hold = math.inf
                if hold > 0:
                    self._nav = _Nav.HOLD
                    self._hold_until_s = sim_s + hold
                    f.collecting[s] = True
                else:
                    self._advance()
        elif self._nav is _Nav.HOLD:
            if sim_s >= self._hold_until_s:
                f.collecting[s] = False
                self._advance()
        elif self._nav is _Nav.DESCEND and z <= _TOUCHDOWN_M:
            self._reach(it.seq)
            self.mission_finished = True
            self._item = None
            self._nav = _Nav.IDLE
            self.touchdown()

    def _advance(self) -> None:
        self._begin_item(self.current_seq + 1)

    def touchdown(self) -> None:
        f, s = self.fleet, self.slot
        f.pos_m[s, 2] = 0.0
        f.target_m[s] = f.pos_m[s]
        f.airborne[s] = False
        f.collecting[s] = False
        f.moving[s] = False
        f.h_speed_m_s[s] = self.cruise_m_s
        self.landed_state = LandedState.ON_GROUND
        self.armed = False
        self._nav = _Nav.IDLE
        self.statustext("Landing detected; disarmed")
        if self.low_battery_rtl:
            self._leave()

    def _battery_failsafe(self) -> None:
        frac = self.battery_fraction
        if frac <= 0.0 and self.mode is not FlightMode.LAND:
            self.low_battery_rtl = True
            self.statustext("Battery depleted: landing", M.MAV_SEVERITY_EMERGENCY)
            self.enter_mode(FlightMode.LAND)
        elif frac < self.cfg.low_battery_fraction and not self.low_battery_rtl:
            self.low_battery_rtl = True
            self.statustext("Low battery: returning to launch", M.MAV_SEVERITY_CRITICAL)
            if self.mode not in (FlightMode.LAND, FlightMode.RTL):
                self.enter_mode(FlightMode.RTL)

    def _leave(self) -> None:
        if self.cfg.recharge_s is None:
            self.phase = VehiclePhase.LEFT
            log.info("vehicle %d left the swarm (low battery, no recharge)", self.sysid)
        else:
            self.phase = VehiclePhase.RECHARGING
            self._used_at_leave_j = float(self.fleet.used_j[self.slot])
            self.recharge_until_s = self.sim_s + self.cfg.recharge_s
            log.info(
                "vehicle %d left the swarm to recharge for %.0f s", self.sysid, self.cfg.recharge_s
            )

    def _rejoin(self, sim_s: float) -> None:
        log.info("vehicle %d recharged; rejoining", self.sysid)
        self.fleet.used_j[self.slot] = 0.0
        self.phase = VehiclePhase.ACTIVE
        self._boot(wall_s=self.now_wall_s, sim_s=sim_s)
        self.statustext("Battery replaced; ready")

    sim_s = 0.0
    _used_at_leave_j = 0.0

    # == wall-clock timers and telemetry ===================================================
    def timers(self, wall_s: float) -> None:
        self.now_wall_s = wall_s
        if not self.on_link:
            return
        self.mission.tick(wall_s)
        timeout = self.params["COM_DL_LOSS_T"] or None  # 0 disables, as in PX4's -1
        if (
            timeout is not None
            and self.gcs_seen
            and not self.gcs_lost
            and wall_s - self.gcs_last_wall_s > timeout
        ):
            self.gcs_lost = True
            log.info(
                "vehicle %d: no GCS heartbeat for %.1f s", self.sysid, wall_s - self.gcs_last_wall_s
            )
            self.statustext("Connection to ground station lost", M.MAV_SEVERITY_CRITICAL)
            if (
                self.armed
                and self.landed_state is not LandedState.ON_GROUND
                and self.mode
                not in (
                    FlightMode.RTL,
                    FlightMode.LAND,
                )
            ):
                self.enter_mode(FlightMode.RTL)

    def telemetry(self, wall_s: float) -> None:
        if not self.on_link:
            return
        self.now_wall_s = wall_s
        for msgid, (period, due) in self.streams.items():
            if wall_s >= due:
                due += period
                if due < wall_s:  # fell behind (a stall): do not burst to catch up
                    due = wall_s + period
                self.streams[msgid] = (period, due)
                msg = STREAMS[msgid](self)
                if msg is not None:  # e.g. no position before the estimator is ready
                    self.send(msg)

    def send_mission_current(self) -> None:
        if self.on_link:
            self.send(mission_current(self))

    # == snapshot ==========================================================================
    def snapshot(self, sim_s: float) -> VehicleSnapshot:
        f, s = self.fleet, self.slot
        lat, lon = local_to_geodetic(
            f.pos_m[s, 0],
            f.pos_m[s, 1],
            origin_lat_deg=self.origin[0],
            origin_lon_deg=self.origin[1],
        )
        return VehicleSnapshot(
            sysid=self.sysid,
            phase=self.phase,
            port=self.port,
            lat_deg=float(lat),
            lon_deg=float(lon),
            relative_alt_m=float(f.pos_m[s, 2]),
            home_lat_deg=self.home_lat_deg,
            home_lon_deg=self.home_lon_deg,
            armed=self.armed,
            mode=self.mode,
            landed_state=self.landed_state,
            battery_fraction=self.battery_fraction,
            battery_used_j=float(f.used_j[s]),
            mission_items=self.mission.mission,
            current_seq=self.current_seq,
            reached_seqs=tuple(self.reached),
            mission_finished=self.mission_finished,
            gcs_link_lost=self.gcs_lost,
            sim_time_s=sim_s,
            counters=LinkCounters(**vars(self.counters)),
        )


_HANDLERS: dict[int, Callable[[Vehicle, mavlink.MAVLink_message, float], None]] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: Vehicle._on_heartbeat,
    M.MAVLINK_MSG_ID_COMMAND_LONG: Vehicle._on_command_long,
    M.MAVLINK_MSG_ID_COMMAND_INT: Vehicle._on_command_int,
    M.MAVLINK_MSG_ID_SET_MODE: Vehicle._on_set_mode,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: Vehicle._on_param_request_list,
    M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: Vehicle._on_param_request_read,
    M.MAVLINK_MSG_ID_PARAM_SET: Vehicle._on_param_set,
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


def _default_params(cfg: VehicleConfig, sysid: int, accel_m_s2: float) -> dict[str, float]:
    """The few PX4 parameters a ground station may read and set (all REAL32 on the wire).
    They are live: MIS_TAKEOFF_ALT, NAV_ACC_RAD, MPC_XY_CRUISE, RTL_RETURN_ALT and COM_DL_LOSS_T
    (0 disables the GCS-loss failsafe) change how the vehicle flies; the rest are read-only
    information. They survive a battery-swap reboot, as PX4's do. The ArduPilot personality shows
    them under ArduCopter's names and units (WPNAV_SPEED cm/s, ...; ``Personality.wire_param``)."""
    return {
        "MAV_SYS_ID": float(sysid),
        "MIS_TAKEOFF_ALT": cfg.takeoff_alt_m,
        "NAV_ACC_RAD": cfg.acceptance_radius_m,
        "MPC_XY_CRUISE": cfg.speed_m_s,
        "MPC_Z_VEL_MAX_UP": cfg.vertical_speed_m_s,
        "RTL_RETURN_ALT": cfg.rtl_alt_m,
        "COM_DL_LOSS_T": cfg.gcs_timeout_s if cfg.gcs_timeout_s is not None else 0.0,
        "BAT_LOW_THR": cfg.low_battery_fraction,
        "MPC_ACC_HOR": accel_m_s2 if math.isfinite(accel_m_s2) else 0.0,  # 0: no limit (point mass)
    }
