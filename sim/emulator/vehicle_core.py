"""The state every part of an emulated vehicle shares, declared once (named ``VehicleCore`` so as
not to collide with the ground station's :class:`mavlink_bridge.state.VehicleState`).

:class:`~sim.emulator.vehicle.Vehicle` is a thin front over four parts, one job each
(:class:`~sim.emulator.vehicle_io.VehicleIO`, :class:`~sim.emulator.params.ParamServer`,
:class:`~sim.emulator.flight.FlightModes`, :class:`~sim.emulator.sequencer.MissionSequencer`).
The parts read and write one vehicle's state and call one another; :class:`VehicleCore` is
their common base and says what that state is (class-level annotations, set by
``Vehicle.__init__`` and ``Vehicle._boot``) and which operations one part may ask of another
(the methods below, each implemented by exactly one part or by the front). The command
handlers (:mod:`sim.emulator.commands`) and the telemetry builders
(:mod:`sim.emulator.telemetry`) take a :class:`VehicleCore` too, so none of them needs the
front.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.types import FlightMode, LandedState, LinkCounters, MissionItem, VehiclePhase

if TYPE_CHECKING:
    from sim.emulator.faults import LinkImpairment
    from sim.emulator.firmware import Personality
    from sim.emulator.fleet_arrays import Addr, FleetArrays, NavState, RtlStage, VehicleConfig
    from sim.emulator.mission_protocol import MissionProtocol
    from sim.emulator.wire import SigningState

__all__ = ["VehicleCore"]


class VehicleCore:
    """What one emulated vehicle is: identity, link, configuration, flight and mission state.

    Nothing here runs on its own; see the module docstring for who sets and who implements what.
    """

    # -- identity and configuration (Vehicle.__init__) ------------------------------------
    sysid: int
    slot: int  #: row in ``fleet``
    port: int
    fleet: FleetArrays
    cfg: VehicleConfig
    fw: Personality
    origin: tuple[float, float]  #: (lat_deg, lon_deg) of the swarm frame's origin
    home_m: NDArray[np.float64]  #: (3,) east, north, up in the swarm frame
    home_lat_deg: float
    home_lon_deg: float
    accel_m_s2: float
    params: dict[str, float]  #: PX4 names, PX4 units (:mod:`sim.emulator.params`)
    phase: VehiclePhase
    _rng: np.random.Generator

    # -- link (VehicleIO) ------------------------------------------------------------------
    enc: mavlink.MAVLink
    dec: mavlink.MAVLink
    signing: SigningState | None
    gcs_addr: Addr | None
    sendto: Callable[[bytes, Addr], None]
    peers: dict[Addr, float]  #: address -> wall_s last heard
    counters: LinkCounters
    link: LinkImpairment
    mission: MissionProtocol
    streams: dict[int, tuple[float, float]]  #: msgid -> (period_s, next due wall_s)
    on_stream_period: Callable[[float], None] | None
    gcs_seen: bool
    gcs_last_wall_s: float
    gcs_lost: bool
    now_wall_s: float = 0.0

    # -- flight (FlightModes) --------------------------------------------------------------
    sim_s: float = 0.0
    boot_sim_s: float
    armed: bool
    mode: FlightMode
    landed_state: LandedState
    cruise_m_s: float
    takeoff_alt_m: float = 10.0
    low_battery_rtl: bool
    recharge_until_s: float | None
    _rtl_stage: RtlStage
    _used_at_leave_j: float = 0.0

    # -- mission in flight (MissionSequencer) ----------------------------------------------
    #: simulated time until which MISSION_START is refused (the firmware's mission check)
    mission_checked_sim_s: float
    current_seq: int
    reached: list[int]
    mission_finished: bool
    _nav: NavState
    _item: MissionItem | None
    _hold_until_s: float
    _jumps_left: dict[int, int]  #: DO_JUMP seq -> repeats left

    # -- derived state ---------------------------------------------------------------------
    @property
    def on_link(self) -> bool:
        """Sends and hears: active, or recharging where the configuration keeps it talking."""
        if self.phase is VehiclePhase.ACTIVE:
            return True
        return self.phase is VehiclePhase.RECHARGING and not self.cfg.recharge_silent

    @property
    def estimator_ready(self) -> bool:
        """Whether the position estimate is ready (``estimator_ready_s`` after boot)."""
        return self.sim_s - self.boot_sim_s >= self.cfg.estimator_ready_s

    @property
    def battery_fraction(self) -> float:
        return max(0.0, 1.0 - float(self.fleet.used_j[self.slot]) / self.cfg.battery_j)

    # -- what one part asks of another (each implemented once, named in the docstring) ------
    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Encode and send a message (VehicleIO)."""
        raise NotImplementedError

    def _start_rtl(self) -> None:
        """Begin a return to launch: climb, return, descend (FlightModes)."""
        raise NotImplementedError

    def statustext(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        """Send a STATUSTEXT (VehicleIO)."""
        raise NotImplementedError

    def arm(self) -> int:
        """Arm; the ``MAV_RESULT`` (FlightModes)."""
        raise NotImplementedError

    def disarm(self) -> None:
        """Disarm, falling if in the air (FlightModes)."""
        raise NotImplementedError

    def touchdown(self) -> None:
        """On the ground: stop, disarm, and leave the swarm if the battery is low (FlightModes)."""
        raise NotImplementedError

    def request_mode(self, mode: FlightMode) -> int:
        """A mode change a ground station asked for; the ``MAV_RESULT`` (FlightModes)."""
        raise NotImplementedError

    def enter_mode(self, mode: FlightMode) -> None:
        """Switch to ``mode`` and set the targets it flies to (FlightModes)."""
        raise NotImplementedError

    def set_current(self, seq: int) -> bool:
        """Fly the mission from ``seq``; ``False`` if out of range (MissionSequencer)."""
        raise NotImplementedError

    def _begin_item(self, seq: int) -> None:
        """Start flying mission item ``seq`` (MissionSequencer)."""
        raise NotImplementedError

    def _mission_step(self, dist_h_m: float, dz_m: float, z: float, sim_s: float) -> None:
        """The mission's logic after one kinematic step (MissionSequencer)."""
        raise NotImplementedError

    def _mission_changed(self) -> None:
        """A new mission was uploaded or the old one cleared (MissionSequencer)."""
        raise NotImplementedError

    def send_mission_current(self) -> None:
        """Send MISSION_CURRENT now (the front)."""
        raise NotImplementedError

    def _boot(self, *, wall_s: float, sim_s: float) -> None:
        """Power-on state, also after a battery swap (the front)."""
        raise NotImplementedError
