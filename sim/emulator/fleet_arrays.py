"""State shared by the parts of an emulated vehicle (:mod:`sim.emulator.vehicle`): the swarm's
:class:`VehicleConfig`, the numpy :class:`FleetArrays` of every vehicle's kinematic state, the
navigator's states and the PX4 parameter defaults."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from sim.emulator.kinematics import battery_drain_j, step_with_accel
from sim.emulator.streams import DEFAULT_STREAM_RATES_HZ
from sim.emulator.types import Kinematics, MissionEndAction
from sim.mavlink_enums import Firmware

__all__ = ["VehicleConfig", "FleetArrays", "NavState", "RtlStage", "Addr", "default_params"]

Addr = tuple[str, int]

#: altitude within which a target altitude counts as reached (m)
ALT_ACCEPT_M = 1.0
#: height below which a descending vehicle has touched down (m)
TOUCHDOWN_M = 0.05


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
    firmware: Firmware | str = Firmware.PX4
    estimator_ready_s: float = 0.0
    kinematics: Kinematics | str = Kinematics.POINT
    home_amsl_m: float = 0.0
    stream_rates_hz: dict[int, float] = field(default_factory=lambda: dict(DEFAULT_STREAM_RATES_HZ))
    mission_item_timeout_s: float = 0.5
    mission_max_retries: int = 5
    legacy_mission_requests: bool = False


class FleetArrays:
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

    def step(self, config: VehicleConfig, *, dt_s: float) -> tuple[list[float], list[float]]:
        """Fly every moving slot ``dt_s`` simulated seconds toward its target
        (:func:`~sim.emulator.kinematics.step_with_accel`) and drain its battery (eq. 12,
        :func:`~sim.emulator.kinematics.battery_drain_j`, capped at ``battery_j``).

        Returns the distance left to each slot's target, horizontal and vertical (target minus
        position), as lists indexed by slot (what :meth:`FlightModes.update` takes).
        """
        pos, speed, dist_h, dz = step_with_accel(
            self.pos_m,
            self.target_m,
            speed_h_m_s=self.speed_h_m_s,
            max_h_speed_m_s=self.h_speed_m_s,
            accel_m_s2=self.accel_m_s2,
            v_speed_m_s=self.v_speed_m_s,
            dt_s=dt_s,
            active=self.moving,
        )
        self.pos_m[:] = pos
        self.speed_h_m_s[:] = speed
        self.used_j += battery_drain_j(
            p_oper_w=config.p_oper_w,
            p_comm_w=config.p_comm_w,
            dt_s=dt_s,
            airborne=self.airborne,
            collecting=self.collecting,
        )
        np.minimum(self.used_j, config.battery_j, out=self.used_j)
        return dist_h.tolist(), dz.tolist()


class NavState(Enum):
    """Where the mission sequencer is with its active item."""

    IDLE = "idle"
    GOTO = "goto"  # flying to the active item
    HOLD = "hold"  # at the item, waiting out its hold time
    DESCEND = "descend"  # landing part of a NAV_LAND item
    RETURN = "return"  # a NAV_RETURN_TO_LAUNCH item flown in AUTO (ArduCopter)


class RtlStage(Enum):
    """The three legs of a return to launch."""

    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"


def default_params(cfg: VehicleConfig, sysid: int, accel_m_s2: float) -> dict[str, float]:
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
