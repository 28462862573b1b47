"""Pure, vectorised vehicle physics: geodesy, one kinematic step for all vehicles, battery drain.

Local frame as in :mod:`sim.grid`: x east, y north, z up (metres), origin at the swarm origin
(``home_lat_lon``, the south-west corner of the scenario area).

Departures from a real multicopter, on purpose:

* by default point-mass kinematics, no acceleration limits: a vehicle moves toward its target at a
  constant horizontal speed (the paper's V) and a separate vertical speed, and stops exactly on
  the target (:func:`step_toward`); with the firmware's kinematics (``kinematics="firmware"``)
  it accelerates, cruises and brakes to a stop at every target with a trapezoidal speed profile
  (:func:`step_with_accel`) -- no jerk limit, no corner cutting, no wind;
* geodesy is :mod:`sim.geo`'s (WGS84, a transverse Mercator centred on the origin), the same
  Earth model as the bridge and the service, so an emulated vehicle's reported position maps
  to the cell the planner meant (the sphere used here before was ~2 m off over 440 m).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from sim.energy import uav_energy_j
from sim.geo import GeoOrigin, local_to_wgs84, wgs84_to_local

__all__ = [
    "EARTH_RADIUS_M",
    "local_to_geodetic",
    "geodetic_to_local",
    "step_toward",
    "step_with_accel",
    "battery_drain_j",
]

#: WGS-84 equatorial radius (m), kept for callers of the old sphere; the geodesy is sim.geo's
EARTH_RADIUS_M = 6_378_137.0


def _origin(lat_deg: float, lon_deg: float) -> GeoOrigin:
    # GeoOrigin is frozen and hashable; sim.geo caches its pyproj Transformer per origin
    return GeoOrigin(float(lat_deg), float(lon_deg))


def local_to_geodetic(
    east_m: NDArray[np.float64] | float,
    north_m: NDArray[np.float64] | float,
    *,
    origin_lat_deg: float,
    origin_lon_deg: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(lat_deg, lon_deg) of local points, any broadcastable shapes (:func:`sim.geo.local_to_wgs84`)."""
    return local_to_wgs84(east_m, north_m, origin=_origin(origin_lat_deg, origin_lon_deg))


def geodetic_to_local(
    lat_deg: NDArray[np.float64] | float,
    lon_deg: NDArray[np.float64] | float,
    *,
    origin_lat_deg: float,
    origin_lon_deg: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(east_m, north_m) of geodetic points; the inverse of :func:`local_to_geodetic`."""
    return wgs84_to_local(lat_deg, lon_deg, origin=_origin(origin_lat_deg, origin_lon_deg))


def step_toward(
    pos_m: NDArray[np.float64],
    target_m: NDArray[np.float64],
    *,
    h_speed_m_s: NDArray[np.float64],
    v_speed_m_s: NDArray[np.float64],
    dt_s: float,
    active: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Move every active vehicle toward its target for ``dt_s`` seconds.

    :param pos_m: positions ``(n, 3)`` [east, north, up].
    :param target_m: targets ``(n, 3)``.
    :param h_speed_m_s: horizontal speed of each vehicle ``(n,)``.
    :param v_speed_m_s: vertical speed of each vehicle ``(n,)``.
    :param active: ``(n,)`` mask; inactive vehicles do not move.
    :returns: (new positions ``(n, 3)``, horizontal distance left ``(n,)``, vertical distance
        left ``(n,)``, signed: target minus position).
    """
    delta = target_m - pos_m
    dist_h = np.hypot(delta[:, 0], delta[:, 1])
    step_h = np.minimum(h_speed_m_s * dt_s, dist_h)
    scale = np.divide(step_h, dist_h, out=np.zeros_like(dist_h), where=dist_h > 1e-9)
    dz = delta[:, 2]
    step_z = np.clip(dz, -v_speed_m_s * dt_s, v_speed_m_s * dt_s)
    moved = np.empty_like(pos_m)
    moved[:, 0] = pos_m[:, 0] + delta[:, 0] * scale
    moved[:, 1] = pos_m[:, 1] + delta[:, 1] * scale
    moved[:, 2] = pos_m[:, 2] + step_z
    new_pos = np.where(active[:, None], moved, pos_m)
    left = target_m - new_pos
    return new_pos, np.hypot(left[:, 0], left[:, 1]), left[:, 2]


def step_with_accel(
    pos_m: NDArray[np.float64],
    target_m: NDArray[np.float64],
    *,
    speed_h_m_s: NDArray[np.float64],
    max_h_speed_m_s: NDArray[np.float64],
    accel_m_s2: NDArray[np.float64],
    v_speed_m_s: NDArray[np.float64],
    dt_s: float,
    active: NDArray[np.bool_],
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Move every active vehicle toward its target for ``dt_s`` seconds, with a horizontal
    acceleration limit and a stop at the target (a copter's waypoint navigation, simplified).

    Horizontally each vehicle accelerates at ``accel_m_s2`` up to ``max_h_speed_m_s`` and brakes
    at the same rate so that it arrives at its target with zero speed: the speed after the step
    is ``min(v + a dt, v_max, sqrt(2 a d))`` for ``d`` the distance left (the trapezoidal
    profile of a straight leg, without the jerk limit of ArduCopter's S-curves or PX4's
    trajectories). Vertically it climbs and descends at the constant ``v_speed_m_s``. An
    infinite ``accel_m_s2`` gives :func:`step_toward`'s point mass.

    :param pos_m: positions ``(n, 3)`` [east, north, up]. :param target_m: targets ``(n, 3)``.
    :param speed_h_m_s: horizontal speed of each vehicle now ``(n,)``.
    :param max_h_speed_m_s: cruise speed ``(n,)``. :param accel_m_s2: acceleration ``(n,)``.
    :param v_speed_m_s: climb/descent rate ``(n,)``. :param active: ``(n,)``; others stay put.
    :returns: (new positions ``(n, 3)``, new horizontal speeds ``(n,)``, horizontal distance
        left ``(n,)``, vertical distance left ``(n,)``, signed: target minus position).
    """
    delta = target_m - pos_m
    dist_h = np.hypot(delta[:, 0], delta[:, 1])
    with np.errstate(invalid="ignore"):
        brake = np.sqrt(2.0 * accel_m_s2 * dist_h)
    brake = np.where(np.isfinite(brake), brake, np.inf)
    speed = np.minimum(np.minimum(speed_h_m_s + accel_m_s2 * dt_s, max_h_speed_m_s), brake)
    # the distance covered at the mean of the old and new speed, never past the target
    step_h = np.minimum(0.5 * (np.minimum(speed_h_m_s, max_h_speed_m_s) + speed) * dt_s, dist_h)
    step_h = np.where(np.isfinite(accel_m_s2), step_h, np.minimum(max_h_speed_m_s * dt_s, dist_h))
    scale = np.divide(step_h, dist_h, out=np.zeros_like(dist_h), where=dist_h > 1e-9)
    dz = delta[:, 2]
    step_z = np.clip(dz, -v_speed_m_s * dt_s, v_speed_m_s * dt_s)
    moved = np.empty_like(pos_m)
    moved[:, 0] = pos_m[:, 0] + delta[:, 0] * scale
    moved[:, 1] = pos_m[:, 1] + delta[:, 1] * scale
    moved[:, 2] = pos_m[:, 2] + step_z
    new_pos = np.where(active[:, None], moved, pos_m)
    new_speed = np.where(active & (dist_h - step_h > 1e-6), speed, 0.0)
    left = target_m - new_pos
    return new_pos, new_speed, np.hypot(left[:, 0], left[:, 1]), left[:, 2]


def battery_drain_j(
    *,
    p_oper_w: float,
    p_comm_w: float,
    dt_s: float,
    airborne: NDArray[np.bool_],
    collecting: NDArray[np.bool_],
) -> NDArray[np.float64]:
    """Energy each vehicle spends in one step, ``(n,)``: the paper's eq. (12) over ``dt_s``.

    Eq. (12) is eps_u = P_oper D_tot + P_comm D_data; over one step D_tot grows by ``dt_s``
    while airborne and D_data by ``dt_s`` while collecting (holding at a waypoint), so the drain
    is ``P_oper dt`` airborne plus ``P_comm dt`` collecting. A vehicle on the ground spends nothing
    (the paper does not model idle power).
    """
    return np.asarray(
        uav_energy_j(
            p_oper_w=p_oper_w,
            p_comm_w=p_comm_w,
            d_tot_s=airborne * dt_s,
            d_data_s=(collecting & airborne) * dt_s,
        ),
        dtype=float,
    )
