"""One emulated quadrotor: dispatch, the mode machine, the mission sequencer and failsafes.

Positions, targets, speeds and energy of all vehicles live in one
:class:`~sim.emulator.fleet_arrays.FleetArrays` of numpy arrays that the swarm steps in one call
(:func:`sim.emulator.kinematics.step_with_accel`); each :class:`Vehicle` owns one row
(``slot``) and the discrete logic around it. :class:`Vehicle` is the thin front that holds the
state (declared once, in :class:`~sim.emulator.vehicle_core.VehicleCore`, the parts' common
base) and wires the parts, one job each:

* :class:`~sim.emulator.vehicle_io.VehicleIO` -- MAVLink in and out, dispatch, COMMAND_ACK;
* :class:`~sim.emulator.params.ParamServer` -- the parameter protocol;
* :class:`~sim.emulator.flight.FlightModes` -- arming, modes, failsafes, recharge;
* :class:`~sim.emulator.sequencer.MissionSequencer` -- the mission items in flight;
* the command handlers (:mod:`sim.emulator.commands`), the telemetry builders
  (:mod:`sim.emulator.telemetry`) and the mission transfer protocol
  (:mod:`sim.emulator.mission_protocol`).

Clocks: ``sim_s`` is simulated time (scaled by ``speedup``) and drives flight, hold times,
energy and recharging; ``wall_s`` is the event loop's monotonic clock and drives telemetry
rates and every protocol timer (mission transfers, GCS-loss failsafe, link faults).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.faults import LinkImpairment
from sim.emulator.firmware import Personality, personality
from sim.emulator.fleet_arrays import (
    Addr,
    FleetArrays,
    NavState,
    RtlStage,
    VehicleConfig,
    default_params,
)
from sim.emulator.flight import FlightModes
from sim.emulator.kinematics import local_to_geodetic
from sim.emulator.mission_protocol import MissionProtocol
from sim.emulator.params import ParamServer
from sim.emulator.sequencer import MissionSequencer
from sim.emulator.telemetry import DEFAULT_STREAM_RATES_HZ, STREAMS, mission_current
from sim.emulator.types import (
    FlightMode,
    Kinematics,
    LandedState,
    LinkCounters,
    MissionItem,
    VehiclePhase,
    VehicleSnapshot,
)
from sim.emulator.vehicle_io import VehicleIO
from sim.emulator.wire import SigningState, signing_timestamp_now

log = logging.getLogger(__name__)
M = mavlink

__all__ = ["VehicleConfig", "FleetArrays", "Vehicle", "DEFAULT_STREAM_RATES_HZ"]


class Vehicle(VehicleIO, ParamServer, FlightModes, MissionSequencer):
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
        fleet: FleetArrays,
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
        if config.kinematics == Kinematics.FIRMWARE:
            config = dataclasses.replace(
                config,
                speed_m_s=self.fw.cruise_m_s,
                vertical_speed_m_s=self.fw.climb_m_s,
                acceptance_radius_m=self.fw.acceptance_radius_m,
            )
            self.cfg = config
        self.accel_m_s2 = (
            self.fw.accel_m_s2 if config.kinematics == Kinematics.FIRMWARE else math.inf
        )
        self.mission = MissionProtocol(
            send=self.send,
            encoder=self.enc,
            on_mission_changed=self._mission_changed,
            on_set_current=self.set_current,
            item_timeout_s=config.mission_item_timeout_s,
            max_retries=config.mission_max_retries,
            legacy_requests=config.legacy_mission_requests or self.fw.legacy_mission_requests,
            warn_outside_transfer=self.fw.warns_item_outside_transfer,
            statustext=lambda text: self.statustext(text, mavlink.MAV_SEVERITY_CRITICAL),
        )
        #: simulated time until which MISSION_START is refused (the firmware's mission check)
        self.mission_checked_sim_s = -math.inf
        self.peers: dict[Addr, float] = {}
        self.phase = VehiclePhase.ACTIVE
        self.params = default_params(config, sysid, self.accel_m_s2)
        self._boot(wall_s=wall_s, sim_s=sim_s)
        f = fleet
        f.pos_m[slot] = self.home_m
        f.target_m[slot] = self.home_m
        f.used_j[slot] = 0.0

    def _boot(self, *, wall_s: float, sim_s: float) -> None:
        """Power-on state (also after a battery swap)."""
        self.boot_sim_s = sim_s
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed_state = LandedState.ON_GROUND
        self.current_seq = 0
        self.reached: list[int] = []
        self.mission_finished = False
        self._nav = NavState.IDLE
        self._hold_until_s = 0.0
        self._item: MissionItem | None = None
        self._jumps_left: dict[int, int] = {}
        self._rtl_stage = RtlStage.CLIMB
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
            relative_altitude_m=float(f.pos_m[s, 2]),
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
