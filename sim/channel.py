"""Air-to-ground channel, eqs. (1)-(7) of the paper, as pure vectorised numpy.

Every function takes arrays (any broadcastable shape) or scalars and returns the same shape.
Units are in the names: angles in degrees, losses *linear* unless the name says ``_db``,
powers in watts unless ``_dbm``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "SPEED_OF_LIGHT_M_S",
    "db_to_linear",
    "linear_to_db",
    "dbm_to_w",
    "w_to_dbm",
    "distance_m",
    "elevation_deg",
    "los_probability",
    "free_space_factor",
    "path_loss_los",
    "path_loss_nlos",
    "mean_path_loss",
    "channel_gain",
    "received_power_w",
    "rate_bps",
    "min_rate_bps",
    "meets_min_rate",
    "noise_power_w",
    "max_altitude_m",
]

SPEED_OF_LIGHT_M_S = 299_792_458.0

Float = NDArray[np.float64] | float


def db_to_linear(x_db: ArrayLike) -> Float:
    """10^(x/10): a power ratio in dB to a linear factor."""
    return np.power(10.0, np.asarray(x_db, dtype=float) / 10.0)


def linear_to_db(x: ArrayLike) -> Float:
    """10 log10(x)."""
    return 10.0 * np.log10(np.asarray(x, dtype=float))


def dbm_to_w(p_dbm: ArrayLike) -> Float:
    """Power in dBm to watts: 10^((p - 30)/10)."""
    return np.power(10.0, (np.asarray(p_dbm, dtype=float) - 30.0) / 10.0)


def w_to_dbm(p_w: ArrayLike) -> Float:
    """Power in watts to dBm."""
    return 10.0 * np.log10(np.asarray(p_w, dtype=float)) + 30.0


def distance_m(horizontal_m: ArrayLike, altitude_m: ArrayLike) -> Float:
    """d_ui = sqrt(r^2 + h^2), the 3-D distance between a UAV at altitude h and a ground device
    at horizontal distance r (the text under eq. 1)."""
    return np.hypot(np.asarray(horizontal_m, dtype=float), np.asarray(altitude_m, dtype=float))


def elevation_deg(horizontal_m: ArrayLike, altitude_m: ArrayLike) -> Float:
    """Elevation angle theta_ui in degrees (text under eq. 1).

    The paper writes theta = (180/pi) asin(h_i / d_ui) with ``h_i`` the *UAV's* altitude (the
    device is on the ground, z = 0); asin(h/d) equals atan2(h, r), which is what is computed
    here because it stays exact at r = 0.
    """
    return np.degrees(
        np.arctan2(np.asarray(altitude_m, dtype=float), np.asarray(horizontal_m, dtype=float))
    )


def los_probability(elevation_deg: ArrayLike, a: float, b: float) -> Float:
    """Eq. (1): P_LoS = 1 / (1 + a exp(-b (theta - a))), theta in degrees.

    The paper's omega_1 is the Al-Hourani constant ``a`` (it appears twice) and omega_2 is ``b``.
    """
    theta = np.asarray(elevation_deg, dtype=float)
    return 1.0 / (1.0 + a * np.exp(-b * (theta - a)))


def free_space_factor(distance_m: ArrayLike, carrier_hz: float) -> Float:
    """(4 pi f_c d / c)^2, the linear free-space loss shared by eqs. (2)-(3)."""
    d = np.asarray(distance_m, dtype=float)
    return (4.0 * np.pi * carrier_hz * d / SPEED_OF_LIGHT_M_S) ** 2


def path_loss_los(distance_m: ArrayLike, carrier_hz: float, eta_los_db: float) -> Float:
    """Eq. (2): L_LoS = psi_LoS (4 pi f_c d / c)^2, linear; psi is given in dB (3 dB urban)."""
    return db_to_linear(eta_los_db) * free_space_factor(distance_m, carrier_hz)


def path_loss_nlos(distance_m: ArrayLike, carrier_hz: float, eta_nlos_db: float) -> Float:
    """Eq. (3): L_NLoS = psi_NLoS (4 pi f_c d / c)^2, linear; psi in dB (23 dB urban)."""
    return db_to_linear(eta_nlos_db) * free_space_factor(distance_m, carrier_hz)


def mean_path_loss(p_los: ArrayLike, loss_los: ArrayLike, loss_nlos: ArrayLike) -> Float:
    """Eq. (4): L_bar = P_LoS L_LoS + (1 - P_LoS) L_NLoS, averaging the *linear* losses."""
    p = np.asarray(p_los, dtype=float)
    return p * np.asarray(loss_los, dtype=float) + (1.0 - p) * np.asarray(loss_nlos, dtype=float)


def channel_gain(mean_loss: ArrayLike) -> Float:
    """g_bar = 1 / L_bar (text under eq. 4)."""
    return 1.0 / np.asarray(mean_loss, dtype=float)


def received_power_w(tx_power_w: ArrayLike, gain: ArrayLike) -> Float:
    """P_r = P_i g_bar (text under eq. 5), watts."""
    return np.asarray(tx_power_w, dtype=float) * np.asarray(gain, dtype=float)


def rate_bps(bandwidth_hz: ArrayLike, rx_power_w: ArrayLike, noise_w: ArrayLike) -> Float:
    """Eq. (5): rho = B log2(1 + P_r / sigma^2), bit/s."""
    snr = np.asarray(rx_power_w, dtype=float) / np.asarray(noise_w, dtype=float)
    return np.asarray(bandwidth_hz, dtype=float) * np.log2(1.0 + snr)


def min_rate_bps(bandwidth_hz: float, min_snr_db: float) -> float:
    """rho(lb) = B log2(1 + Gamma): the rate at the minimum SNR.

    The paper's eq. (5) defines the threshold with the same formula as the achieved rate; the
    threshold is the achieved rate's value at the minimum SNR Gamma that eq. (7) also uses.
    """
    return float(bandwidth_hz * np.log2(1.0 + db_to_linear(min_snr_db)))


def meets_min_rate(rate: ArrayLike, min_rate: float) -> NDArray[np.bool_]:
    """Eq. (6): rho[m] >= rho(lb)."""
    return np.asarray(rate, dtype=float) >= min_rate


def noise_power_w(noise_dbm: float, bandwidth_hz: float, per_hz: bool) -> float:
    """sigma^2 in watts: ``noise_dbm`` as a density (dBm/Hz) times B, or as a total."""
    total_dbm = noise_dbm + (10.0 * np.log10(bandwidth_hz) if per_hz else 0.0)
    return float(dbm_to_w(total_dbm))


def max_altitude_m(
    *,
    max_tx_power_w: float,
    min_snr_db: float,
    carrier_hz: float,
    noise_w: float,
    eta_los_db: float,
) -> float:
    """Eq. (7) with the square root the free-space model needs.

    At the ceiling the LoS link to the device straight below just reaches Gamma:
    P_max / (psi_LoS F0^2 h^2) = Gamma sigma^2, so h = sqrt(P_max / (Gamma F0^2 sigma^2 psi_LoS)),
    F0 = 4 pi f_c / c. The paper prints the bracket without the square root, which would give
    an altitude in m^2.
    """
    f0 = 4.0 * np.pi * carrier_hz / SPEED_OF_LIGHT_M_S
    gamma = db_to_linear(min_snr_db)
    return float(np.sqrt(max_tx_power_w / (gamma * f0**2 * noise_w * db_to_linear(eta_los_db))))
