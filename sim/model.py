"""The paper's system model assembled for one scenario: per-cell tables that the environments,
the planners, the emulator and the bridge all read.

Each UAV hovers over the centre of the cell it serves at the scenario's altitude and collects
``K_i`` bits from every device in that cell (eq. 8). All tables are computed once, in numpy.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim import channel as ch
from sim import energy as en
from sim.config import Scenario
from sim.errors import ScenarioError
from sim.geo import cells_in_area
from sim.grid import (
    action_distance_m,
    cell_centers_m,
    device_cells,
    device_positions_m,
    move_table,
)

__all__ = ["SystemModel", "link_budget"]


def link_budget(
    *, horizontal_m: float | NDArray, altitude_m: float | NDArray, scenario: Scenario
) -> dict[str, Any]:
    """Eqs. (1)-(7) for one device-UAV geometry; the values ``swarmplan model link`` prints."""
    c = scenario.channel
    a, b, eta_los_db, eta_nlos_db = c.constants()
    noise_w = ch.noise_power_w(c.noise_dbm, c.bandwidth_hz, c.noise_per_hz)
    d = ch.distance_m(horizontal_m, altitude_m)
    theta = ch.elevation_deg(horizontal_m, altitude_m)
    p_los = ch.los_probability(theta, a, b)
    loss = ch.mean_path_loss(
        p_los,
        ch.path_loss_los(d, c.carrier_hz, eta_los_db),
        ch.path_loss_nlos(d, c.carrier_hz, eta_nlos_db),
    )
    p_rx = ch.received_power_w(scenario.devices.tx_power_w, ch.channel_gain(loss))
    rate = ch.rate_bps(c.bandwidth_hz, p_rx, noise_w)
    min_rate = (
        c.min_rate_bps
        if c.min_rate_bps is not None
        else ch.min_rate_bps(c.bandwidth_hz, c.min_snr_db)
    )
    h_max = ch.max_altitude_m(
        max_tx_power_w=scenario.uav.max_tx_power_w,
        min_snr_db=c.min_snr_db,
        carrier_hz=c.carrier_hz,
        noise_w=noise_w,
        eta_los_db=eta_los_db,
    )
    return {
        "horizontal_m": horizontal_m,
        "altitude_m": altitude_m,
        "distance_m": d,
        "elevation_deg": theta,
        "p_los": p_los,
        "path_loss_db": ch.linear_to_db(loss),
        "rx_power_w": p_rx,
        "snr_db": ch.linear_to_db(p_rx / noise_w),
        "rate_bps": rate,
        "min_rate_bps": min_rate,
        "meets_min_rate": ch.meets_min_rate(rate, min_rate),
        "max_altitude_m": h_max,
        "inputs": {
            "carrier_hz": c.carrier_hz,
            "a": a,
            "b": b,
            "eta_los_db": eta_los_db,
            "eta_nlos_db": eta_nlos_db,
            "tx_power_w": scenario.devices.tx_power_w,
            "noise_w": noise_w,
            "bandwidth_hz": c.bandwidth_hz,
            "min_snr_db": c.min_snr_db,
            "uav_max_tx_power_w": scenario.uav.max_tx_power_w,
        },
    }


@dataclass(frozen=True)
class SystemModel:
    """Per-cell tables of one scenario (build with :meth:`from_scenario`).

    Shapes: ``n_cells = rows * cols``; ``n_dev`` devices.
    """

    scenario: Scenario
    rows: int
    cols: int
    move_target: NDArray[np.int64]  # (n_cells, 5): target cell, -1 off the grid
    action_travel_s: NDArray[np.float64]  # (5,): eq. (10) per action; hover adds uav.hover_s
    device_xy_m: NDArray[np.float64]  # (n_dev, 2)
    device_cell: NDArray[np.int64]  # (n_dev,)
    device_rate_bps: NDArray[np.float64]  # (n_dev,): eq. (5) to a UAV over the device's cell centre
    cell_data_s: NDArray[np.float64]  # (n_cells,): eq. (8) for the cell's devices
    # (n_cells,): eq. (6) holds for every device in the cell, and the cell's centre lies inside
    # the area polygon (sim.geo.cells_in_area; every cell without one): the cells a UAV may enter
    cell_rate_ok: NDArray[np.bool_]
    altitude_ok: bool  # eq. (7)
    max_altitude_m: float
    min_rate_bps: float
    strategic: NDArray[np.bool_]  # (n_cells,)
    demand: NDArray[np.int64]  # (n_cells,): phi, 0 off the strategic cells
    strategic_cells: NDArray[np.int64]  # (n_strategic,)
    start_cells: NDArray[np.int64]  # (max_count,)
    energy_ref_j: float  # energy of one average cell move, the reward's unit of energy
    extra: dict[str, Any] = field(default_factory=dict)
    #: time before the first slot, the climb to the altitude (0 in the paper's model); the
    #: core gives each UAV ``T_max - launch_s`` for its slots
    launch_s: float = 0.0

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> SystemModel:
        rows, cols = scenario.grid.rows, scenario.grid.cols
        n_cells = rows * cols
        u = scenario.uav
        centers = cell_centers_m(scenario)
        dev_xy = device_positions_m(scenario)
        dev_cell = device_cells(scenario, dev_xy)
        horiz = np.linalg.norm(dev_xy - centers[dev_cell], axis=1) if len(dev_xy) else np.zeros(0)
        lb = link_budget(horizontal_m=horiz, altitude_m=u.altitude_m, scenario=scenario)
        rate = np.asarray(lb["rate_bps"], dtype=float)
        per_dev_s = en.data_time_s(scenario.devices.packet_bits, rate, axis=None)
        cell_data_s = np.bincount(dev_cell, weights=per_dev_s, minlength=n_cells).astype(float)
        dev_ok = np.asarray(lb["meets_min_rate"], dtype=bool)
        bad_per_cell = np.bincount(dev_cell, weights=(~dev_ok).astype(float), minlength=n_cells)
        kin = u.kinematics
        if kin.model == "copter":
            travel = np.asarray(
                en.copter_leg_time_s(
                    action_distance_m(scenario),
                    speed_m_s=u.speed_m_s,
                    accel_m_s2=kin.accel_m_s2,
                    acceptance_radius_m=kin.acceptance_radius_m,
                ),
                dtype=float,
            )
            launch_s = float(en.climb_time_s(u.altitude_m, kin.climb_m_s))
        else:
            travel = np.asarray(en.travel_time_s(action_distance_m(scenario), u.speed_m_s))
            launch_s = 0.0
        travel[0] = u.hover_s
        if launch_s >= scenario.mission.t_max_s:
            raise ScenarioError(
                [
                    f"mission.t_max_s: {scenario.mission.t_max_s:g} s is used up by the climb to "
                    f"{u.altitude_m:g} m ({launch_s:.1f} s at uav.kinematics.climb_m_s "
                    f"{kin.climb_m_s:g}); raise t_max_s or the climb rate, or lower the altitude"
                ]
            )
        strategic = np.zeros(n_cells, dtype=bool)
        demand = np.zeros(n_cells, dtype=np.int64)
        for sc in scenario.strategic:
            k = sc.cell[0] * cols + sc.cell[1]
            strategic[k] = True
            demand[k] = sc.demand
        starts = np.array([r * cols + c for r, c in scenario.start_cells()], dtype=np.int64)
        mean_move_s = float(np.mean(travel[1:]))
        e_ref = float(
            en.uav_energy_j(
                p_oper_w=u.p_oper_w,
                p_comm_w=u.p_comm_w,
                d_tot_s=mean_move_s + cell_data_s.mean(),
                d_data_s=cell_data_s.mean(),
            )
        )
        return cls(
            scenario=scenario,
            rows=rows,
            cols=cols,
            move_target=move_table(rows, cols),
            action_travel_s=travel,
            device_xy_m=dev_xy,
            device_cell=dev_cell,
            device_rate_bps=rate,
            cell_data_s=cell_data_s,
            cell_rate_ok=(bad_per_cell == 0) & cells_in_area(scenario),
            altitude_ok=bool(u.altitude_m <= lb["max_altitude_m"]),
            max_altitude_m=float(lb["max_altitude_m"]),
            min_rate_bps=float(lb["min_rate_bps"]),
            strategic=strategic,
            demand=demand,
            strategic_cells=np.flatnonzero(strategic),
            start_cells=starts,
            energy_ref_j=max(e_ref, 1e-9),
            launch_s=launch_s,
        )

    @classmethod
    def cached(cls, scenario: Scenario) -> SystemModel:
        """:meth:`from_scenario`, built once per scenario (the last :data:`_MAX_MODELS`
        kept): its arrays are read-only, so sharing it cannot leak a write."""
        return _cached_model(scenario.model_dump_json())

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    def move_energy_j(
        self, action: NDArray[np.int64], target: NDArray[np.int64]
    ) -> NDArray[np.float64]:
        """Eq. (12) for one slot: P_oper (tau + D_data) + P_comm D_data, where D_data is the
        target cell's collection time on a move and 0 on a hover. Shapes broadcast."""
        u = self.scenario.uav
        moving = np.asarray(action) != 0
        d_data = np.where(moving, self.cell_data_s[np.maximum(target, 0)], 0.0)
        d_tot = self.action_travel_s[action] + d_data
        return np.asarray(
            en.uav_energy_j(
                p_oper_w=u.p_oper_w, p_comm_w=u.p_comm_w, d_tot_s=d_tot, d_data_s=d_data
            ),
            dtype=np.float64,
        )


#: scenarios whose :meth:`SystemModel.cached` model is kept (a service sees few)
_MAX_MODELS = 64


@functools.lru_cache(maxsize=_MAX_MODELS)
def _cached_model(scenario_json: str) -> SystemModel:
    model = SystemModel.from_scenario(Scenario.model_validate_json(scenario_json))
    for value in vars(model).values():
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return model
