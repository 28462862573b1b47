"""The sections of a scenario (area, grid, strategic cells, devices, UAVs, channel, mission,
reward weights, swarm dynamics, learning), each a frozen pydantic model that checks its own
fields. :class:`sim.config.Scenario` assembles them and checks the rules between them
(:mod:`sim.config_checks`); import them from :mod:`sim.config`, which re-exports every one.
Kept apart from the scenario so that the cross-field rules and the geometry can name these
types without importing the scenario that calls them.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = [
    "ENVIRONMENT_PRESETS",
    "Cell",
    "OriginConfig",
    "AreaConfig",
    "GridConfig",
    "StrategicCell",
    "DeviceConfig",
    "KinematicsConfig",
    "UavConfig",
    "ChannelConfig",
    "MissionConfig",
    "RewardWeights",
    "ScheduledChange",
    "SwarmDynamics",
    "LearningConfig",
]

#: Al-Hourani / Mozaffari environment constants: (a, b, eta_LoS dB, eta_NLoS dB).
ENVIRONMENT_PRESETS: dict[str, tuple[float, float, float, float]] = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (11.95, 0.14, 3.0, 23.0),
    "dense-urban": (12.08, 0.11, 1.6, 23.0),
    "high-rise": (27.23, 0.08, 2.3, 34.0),
}

Cell = tuple[Annotated[int, Field(ge=0)], Annotated[int, Field(ge=0)]]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class OriginConfig(_Strict):
    """WGS84 position of the area's south-west corner (the local frame's origin, sim.geo)."""

    lat: float = Field(ge=-89.9, le=89.9, description="latitude (degrees, WGS84)")
    lon: float = Field(ge=-180, le=180, description="longitude (degrees, WGS84)")
    alt_amsl_m: float = Field(
        0.0, ge=-500, le=9000, description="ground altitude above mean sea level (m)"
    )


LonLat = tuple[Annotated[float, Field(ge=-180, le=180)], Annotated[float, Field(ge=-90, le=90)]]


class AreaConfig(_Strict):
    """The gridded rectangle and, optionally, where it lies on Earth and the polygon cut from it.

    ``origin`` is the WGS84 south-west corner (default ``sim.geo.DEFAULT_ORIGIN``); cells whose
    centre lies outside ``polygon`` are no-fly for every planner (``sim.geo.cells_in_area``).
    """

    width_m: float = Field(440.0, gt=0, le=100_000, description="east-west size of the area (m)")
    height_m: float = Field(440.0, gt=0, le=100_000, description="north-south size of the area (m)")
    origin: OriginConfig | None = Field(
        None,
        description="WGS84 {lat, lon[, alt_amsl_m]} of the south-west corner; null: the default origin",
    )
    heading_deg: float = Field(
        0.0,
        ge=-360,
        le=360,
        description="grid turn clockwise from true north about the SW corner (origin): row 0's "
        "edge faces this bearing, the rows run along heading + 90",
    )
    polygon: list[LonLat] | None = Field(
        None,
        min_length=3,
        max_length=10_000,
        description="outer ring [[lon, lat], ...] (WGS84) of the flyable area; needs origin",
    )

    @field_validator("polygon")
    @classmethod
    def _ring(cls, v: list[tuple[float, float]] | None) -> list[tuple[float, float]] | None:
        if v is None:
            return v
        distinct = {tuple(p) for p in v}
        if len(distinct) < 3:
            raise ValueError("area.polygon: needs at least 3 distinct [lon, lat] positions")
        return v


class GridConfig(_Strict):
    rows: int = Field(5, ge=1, le=64, description="cells north-south (row 0 is the north edge)")
    cols: int = Field(5, ge=1, le=64, description="cells east-west (col 0 is the west edge)")


class StrategicCell(_Strict):
    cell: Cell = Field(description="[row, col] of the strategic cell")
    demand: int = Field(ge=1, le=1000, description="visits needed per time frame T (phi)")


class DeviceConfig(_Strict):
    per_cell: int = Field(4, ge=0, le=1000, description="IoT devices placed uniformly in each cell")
    positions_m: list[tuple[float, float]] | None = Field(
        None, description="explicit device [x_m, y_m] positions (replace per_cell)"
    )
    tx_power_w: float = Field(0.1, gt=0, le=10, description="device transmit power P_i (W)")
    packet_bits: float = Field(
        1e6, gt=0, le=1e12, description="data per device per visit K_i (bit), Table I"
    )


class KinematicsConfig(_Strict):
    """How the completion time of a move is counted (eqs. 8-11; docs/model.md).

    ``paper``: the paper's point mass, a move takes d / V and the climb is not counted.
    ``copter``: a multicopter's waypoint flight -- the climb to the altitude at ``climb_m_s``
    before the first slot, and every leg accelerated at ``accel_m_s2`` up to V and braked to a
    stop at the next waypoint, reached at ``acceptance_radius_m`` from its centre. The defaults
    are ArduCopter's (WPNAV_ACCEL 2.5 m/s/s, WPNAV_SPEED_UP 2.5 m/s, WPNAV_RADIUS 2 m).
    """

    model: Literal["paper", "copter"] = Field(
        "paper", description="'paper' (point mass) or 'copter'"
    )
    accel_m_s2: float = Field(2.5, gt=0, le=100, description="horizontal acceleration (copter)")
    climb_m_s: float = Field(2.5, gt=0, le=100, description="climb rate to the altitude (copter)")
    acceptance_radius_m: float = Field(
        2.0, ge=0, le=1000, description="waypoint acceptance radius (copter)"
    )


class UavConfig(_Strict):
    count: int = Field(4, ge=1, le=64, description="UAVs active at the start (U)")
    max_count: int = Field(
        8, ge=1, le=64, description="largest swarm the scenario allows (agent slots)"
    )
    start_cells: list[Cell] | None = Field(
        None, description="launch cells by UAV index; default: along the south row, west to east"
    )
    altitude_m: float = Field(100.0, gt=0, le=10_000, description="flight altitude h (m)")
    speed_m_s: float = Field(
        10.0, gt=0, le=100, description="average flight speed V (m/s), Table I"
    )
    p_oper_w: float = Field(
        300.0, ge=0, le=100_000, description="operating power P_oper (W), Table I"
    )
    p_comm_w: float = Field(
        5.0, ge=0, le=10_000, description="communication power P_comm (W), Table I"
    )
    max_tx_power_w: float = Field(
        0.2, gt=0, le=100, description="UAV maximum transmit power P_max (W), Table I"
    )
    battery_j: float = Field(
        360_000.0, gt=0, le=1e9, description="usable battery energy per UAV (J)"
    )
    low_battery_fraction: float = Field(
        0.2,
        ge=0,
        lt=1,
        description="a UAV leaves to recharge when its battery falls below this share",
    )
    hover_s: float = Field(
        0.0,
        ge=0,
        le=3600,
        description="airborne time a hover slot adds to D_com (paper: 0, travel only)",
    )
    kinematics: KinematicsConfig = Field(
        KinematicsConfig(), description="completion-time model of a move: the paper's or a copter's"
    )


class ChannelConfig(_Strict):
    environment: Literal["suburban", "urban", "dense-urban", "high-rise"] = Field(
        "urban", description="preset for a, b, eta_LoS, eta_NLoS"
    )
    a: float | None = Field(
        None, gt=0, le=100, description="override of the LoS constant a (omega_1)"
    )
    b: float | None = Field(
        None, gt=0, le=10, description="override of the LoS constant b (omega_2)"
    )
    eta_los_db: float | None = Field(None, ge=0, le=100, description="override of psi_LoS (dB)")
    eta_nlos_db: float | None = Field(None, ge=0, le=100, description="override of psi_NLoS (dB)")
    carrier_hz: float = Field(2e9, ge=1e6, le=1e12, description="carrier frequency f_c (Hz)")
    bandwidth_hz: float = Field(1e6, gt=0, le=1e10, description="bandwidth B (Hz), Table I")
    noise_dbm: float = Field(
        -170.0, ge=-250, le=0, description="noise sigma^2 (dBm, or dBm/Hz), Table I"
    )
    noise_per_hz: bool = Field(
        True, description="noise_dbm is a density (dBm/Hz) times B; false: total"
    )
    min_snr_db: float = Field(10.0, ge=-30, le=60, description="minimum SNR Gamma (dB)")
    min_rate_bps: float | None = Field(
        None, ge=0, le=1e12, description="minimum rate rho(lb); default B log2(1 + Gamma)"
    )

    def constants(self) -> tuple[float, float, float, float]:
        """(a, b, eta_LoS dB, eta_NLoS dB) after applying overrides to the preset."""
        a, b, el, en = ENVIRONMENT_PRESETS[self.environment]
        return (
            self.a if self.a is not None else a,
            self.b if self.b is not None else b,
            self.eta_los_db if self.eta_los_db is not None else el,
            self.eta_nlos_db if self.eta_nlos_db is not None else en,
        )


class MissionConfig(_Strict):
    slots: int = Field(24, ge=1, le=10_000, description="time slots M in one time frame T")
    t_max_s: float = Field(
        200.0, gt=0, le=1e6, description="completion-time budget T_max per UAV (s)"
    )


class RewardWeights(_Strict):
    valid: float = Field(1.0, ge=0, le=1000, description="Algorithm 1 line 11: +1 for a legal move")
    penalty: float = Field(
        1.0, ge=0, le=1000, description="off-grid, collision or constraint violation"
    )
    energy: float = Field(
        0.1, ge=0, le=1000, description="per energy of one cell move (normalised)"
    )
    strategic: float = Field(
        5.0, ge=0, le=1000, description="times R_Omega (eq. 17) on a strategic visit"
    )
    coverage: float = Field(0.2, ge=0, le=1000, description="first visit of a non-strategic cell")
    unmet_demand: float = Field(
        1.0, ge=0, le=1000, description="end of frame, per unmet strategic visit"
    )


class ScheduledChange(_Strict):
    slot: int = Field(ge=0, le=10_000, description="time slot at which the event happens")
    join: int = Field(0, ge=0, le=64, description="UAVs joining the swarm")
    leave: int = Field(0, ge=0, le=64, description="UAVs leaving the swarm (highest index first)")


class SwarmDynamics(_Strict):
    schedule: list[ScheduledChange] = Field(
        default_factory=list, description="planned joins and leaves"
    )
    join_prob: float = Field(0.0, ge=0, le=1, description="chance per slot that one UAV joins")
    leave_prob: float = Field(
        0.0, ge=0, le=1, description="chance per slot that one UAV leaves (failure)"
    )
    min_uavs: int = Field(1, ge=0, le=64, description="random leaves never go below this")


class LearningConfig(_Strict):
    gamma: float = Field(0.85, gt=0, le=1, description="discount factor, Table I")
    learning_rate: float = Field(1e-4, gt=0, le=1, description="learning rate alpha, Table I")
