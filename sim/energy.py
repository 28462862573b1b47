"""Completion time (eqs. 8-11) and energy (eqs. 12-13), pure vectorised numpy."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "data_time_s",
    "travel_time_s",
    "mission_time_s",
    "completion_time_s",
    "within_time_budget",
    "uav_energy_j",
    "total_energy_j",
    "split_energy_j",
]

Float = NDArray[np.float64] | float


def data_time_s(packet_bits: ArrayLike, rate_bps: ArrayLike, axis: int | None = -1) -> Float:
    """Eq. (8): D_data = sum_i K_i / rho_i over the devices served (along ``axis``)."""
    t = np.asarray(packet_bits, dtype=float) / np.asarray(rate_bps, dtype=float)
    return t if axis is None else np.sum(t, axis=axis)


def travel_time_s(distance_m: ArrayLike, speed_m_s: float) -> Float:
    """Eq. (10): tau_{u,m} = ||Q_u[m+1] - Q_u[m]|| / V."""
    return np.asarray(distance_m, dtype=float) / speed_m_s


def mission_time_s(travel_times_s: ArrayLike, axis: int = -1) -> Float:
    """Eq. (9): D_com = sum over slots of tau (per UAV along ``axis``; sum again for the swarm)."""
    return np.sum(np.asarray(travel_times_s, dtype=float), axis=axis)


def completion_time_s(d_data_s: ArrayLike, d_com_s: ArrayLike) -> Float:
    """Eq. (11): D_tot = D_data + D_com."""
    return np.asarray(d_data_s, dtype=float) + np.asarray(d_com_s, dtype=float)


def within_time_budget(d_tot_s: ArrayLike, t_max_s: float) -> NDArray[np.bool_]:
    """Eq. (11), second part (the LaTeX source's "max_time", 12): D_tot <= T_max."""
    return np.asarray(d_tot_s, dtype=float) <= t_max_s


def uav_energy_j(*, p_oper_w: float, p_comm_w: float, d_tot_s: ArrayLike, d_data_s: ArrayLike) -> Float:
    """Eq. (12): eps_u = P_oper D_tot + P_comm D_data (J)."""
    return p_oper_w * np.asarray(d_tot_s, dtype=float) + p_comm_w * np.asarray(d_data_s, dtype=float)


def total_energy_j(energy_j: ArrayLike, delta: ArrayLike) -> Float:
    """Eq. (13): eps_tot = sum_u delta_{u,i,q} eps_u, with delta = 1 where the energy was spent
    collecting in a strategic location. Sums along the last axis."""
    return np.sum(np.asarray(delta, dtype=float) * np.asarray(energy_j, dtype=float), axis=-1)


def split_energy_j(energy_j: ArrayLike, strategic: ArrayLike) -> tuple[Float, Float]:
    """(strategic, non-strategic) energy: eq. (13) with delta and with 1 - delta."""
    d = np.asarray(strategic, dtype=float)
    return total_energy_j(energy_j, d), total_energy_j(energy_j, 1.0 - d)
