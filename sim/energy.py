"""Completion time (eqs. 8-11) and energy (eqs. 12-13), pure vectorised numpy."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "data_time_s",
    "travel_time_s",
    "copter_leg_time_s",
    "climb_time_s",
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


def copter_leg_time_s(
    distance_m: ArrayLike, *, speed_m_s: float, accel_m_s2: float, acceptance_radius_m: float = 0.0
) -> Float:
    """Eq. (10) for a multicopter flying waypoint to waypoint (a departure from the paper's
    point mass, docs/model.md): from rest it accelerates at ``a`` up to ``V``, cruises, and
    brakes at ``a`` to stop on the next waypoint, which counts as reached once it is within the
    acceptance radius ``r`` of it (the braking goes on during the hold there).

    Rest to rest over ``d`` takes ``d / V + V / a`` when ``d >= V^2 / a``, else ``2 sqrt(d / a)``
    (it never reaches ``V``); the leg's time is when that profile first comes within ``r`` of
    the end: ``r`` inside the braking (``r <= d_b``, ``d_b`` the braking distance) saves
    ``sqrt(2 r / a)``, a longer ``r`` ends the leg in the cruise or the acceleration. ``d = 0``
    (a hover) takes 0 s. Any shape.
    """
    d = np.maximum(np.asarray(distance_m, dtype=float), 0.0)
    v, a = float(speed_m_s), float(accel_m_s2)
    cruise = d >= v * v / a
    v_top = np.where(cruise, v, np.sqrt(a * d))  # the top speed of the profile
    t_acc = v_top / a
    d_acc = 0.5 * a * t_acc**2  # also the braking distance d_b
    rest_to_rest = np.where(cruise, d / v + v / a, 2.0 * t_acc)
    r = np.minimum(float(acceptance_radius_m), d)
    x = d - r  # where the leg ends
    t_brake = rest_to_rest - np.sqrt(2.0 * np.minimum(r, d_acc) / a)  # x inside the braking
    t_cruise = t_acc + (x - d_acc) / v  # x inside the cruise (only when cruise)
    t_accel = np.sqrt(2.0 * x / a)  # x inside the acceleration
    t = np.where(r <= d_acc, t_brake, np.where(x >= d_acc, t_cruise, t_accel))
    return np.where(d > 0, t, 0.0)


def climb_time_s(altitude_m: ArrayLike, climb_m_s: float) -> Float:
    """Time of the vertical takeoff to the mission altitude at a constant climb rate (the paper
    counts none; docs/model.md)."""
    return np.asarray(altitude_m, dtype=float) / float(climb_m_s)


def mission_time_s(travel_times_s: ArrayLike, axis: int = -1) -> Float:
    """Eq. (9): D_com = sum over slots of tau (per UAV along ``axis``; sum again for the swarm)."""
    return np.sum(np.asarray(travel_times_s, dtype=float), axis=axis)


def completion_time_s(d_data_s: ArrayLike, d_com_s: ArrayLike) -> Float:
    """Eq. (11): D_tot = D_data + D_com."""
    return np.asarray(d_data_s, dtype=float) + np.asarray(d_com_s, dtype=float)


def within_time_budget(d_tot_s: ArrayLike, t_max_s: float) -> NDArray[np.bool_]:
    """Eq. (11), second part (the LaTeX source's "max_time", 12): D_tot <= T_max."""
    return np.asarray(d_tot_s, dtype=float) <= t_max_s


def uav_energy_j(
    *, p_oper_w: float, p_comm_w: float, d_tot_s: ArrayLike, d_data_s: ArrayLike
) -> Float:
    """Eq. (12): eps_u = P_oper D_tot + P_comm D_data (J)."""
    return p_oper_w * np.asarray(d_tot_s, dtype=float) + p_comm_w * np.asarray(
        d_data_s, dtype=float
    )


def total_energy_j(energy_j: ArrayLike, delta: ArrayLike) -> Float:
    """Eq. (13): eps_tot = sum_u delta_{u,i,q} eps_u, with delta = 1 where the energy was spent
    collecting in a strategic location. Sums along the last axis."""
    return np.sum(np.asarray(delta, dtype=float) * np.asarray(energy_j, dtype=float), axis=-1)


def split_energy_j(energy_j: ArrayLike, strategic: ArrayLike) -> tuple[Float, Float]:
    """(strategic, non-strategic) energy: eq. (13) with delta and with 1 - delta."""
    d = np.asarray(strategic, dtype=float)
    return total_energy_j(energy_j, d), total_energy_j(energy_j, 1.0 - d)
