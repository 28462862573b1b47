"""The emulator swarm's arguments, checked, the vehicle configuration they make, and the signing
timestamps kept across restarts.

Kept apart from :mod:`sim.emulator.swarm` (sockets, the loop and the tick) because none of it
touches the network: every bad argument is named in one
:class:`~sim.emulator.types.EmulatorError` before any socket is opened.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.config import Scenario
from sim.emulator.firmware import PERSONALITIES
from sim.emulator.fleet_arrays import VehicleConfig
from sim.emulator.kinematics import geodetic_to_local
from sim.emulator.telemetry import DEFAULT_STREAM_RATES_HZ, STREAM_NAMES
from sim.emulator.types import EmulatorError, Kinematics, MissionEndAction
from sim.geo import GeoOrigin, cell_center_wgs84
from sim.grid import cell_centers_m
from sim.mavlink_enums import Firmware

log = logging.getLogger(__name__)

__all__ = [
    "start_positions_m",
    "check_swarm_arguments",
    "vehicle_config",
    "load_signing_state",
    "save_signing_state",
]


def check_swarm_arguments(
    *,
    n_vehicles: int,
    base_port: int,
    gcs_port: int | None,
    speedup: float,
    telemetry_hz: float,
    home_lat_lon: tuple[float, float],
    signing_key: bytes | None,
    gcs_timeout_s: float | None,
    recharge_s: float | None,
    firmware: Firmware | str,
    kinematics: Kinematics | str,
    estimator_ready_s: float,
    stream_rates_hz: Mapping[str, float] | None,
) -> dict[int, float]:
    """Check :class:`~sim.emulator.swarm.EmulatorSwarm`'s arguments (its docstring says what
    each means); returns the telemetry rates by message id. Raises one
    :class:`~sim.emulator.types.EmulatorError` naming every bad argument and its range."""
    problems = []
    if not 0 <= n_vehicles <= 255:
        problems.append(f"n_vehicles: {n_vehicles} is outside 0..255 (MAVLink sysids)")
    if base_port != 0 and not 1 <= base_port <= 65535 - max(n_vehicles, 1):
        problems.append(
            f"base_port: {base_port} leaves no room for {n_vehicles} ports; use 1024..{65535 - n_vehicles} or 0"
        )
    if gcs_port is not None and not 1 <= gcs_port <= 65535:
        problems.append(f"gcs_port: {gcs_port} is not a UDP port (1..65535)")
    if not (math.isfinite(speedup) and 0 < speedup <= 10_000):
        problems.append(f"speedup: {speedup} must be in (0, 10000]")
    if not 0 < telemetry_hz <= 100:
        problems.append(f"telemetry_hz: {telemetry_hz} must be in (0, 100]")
    lat, lon = home_lat_lon
    if not (-89 <= lat <= 89 and -180 <= lon <= 180):
        problems.append(
            f"home_lat_lon: ({lat}, {lon}) is not a position; lat -89..89, lon -180..180"
        )
    if signing_key is not None and len(signing_key) != 32:
        problems.append(f"signing_key: {len(signing_key)} bytes; a MAVLink 2 key is 32 bytes")
    if gcs_timeout_s is not None and gcs_timeout_s <= 0:
        problems.append(f"gcs_timeout_s: {gcs_timeout_s} must be > 0 or None")
    if recharge_s is not None and recharge_s < 0:
        problems.append(f"recharge_s: {recharge_s} must be >= 0 or None")
    if firmware not in PERSONALITIES:
        problems.append(f"firmware: {firmware!r} is not one of {sorted(map(str, PERSONALITIES))}")
    if kinematics not in tuple(Kinematics):
        problems.append(f"kinematics: {kinematics!r} is not 'point' or 'firmware'")
    if not (math.isfinite(estimator_ready_s) and estimator_ready_s >= 0):
        problems.append(f"estimator_ready_s: {estimator_ready_s} must be >= 0 s")
    rates = dict(DEFAULT_STREAM_RATES_HZ)
    rates[STREAM_NAMES["GLOBAL_POSITION_INT"]] = telemetry_hz
    for name, hz in (stream_rates_hz or {}).items():
        if name.upper() not in STREAM_NAMES:
            problems.append(
                f"stream_rates_hz: unknown message {name!r}; known: {', '.join(STREAM_NAMES)}"
            )
        elif not 0 <= hz <= 100:
            problems.append(f"stream_rates_hz.{name}: {hz} must be in 0..100 Hz")
        else:
            rates[STREAM_NAMES[name.upper()]] = float(hz)
    if problems:
        raise EmulatorError("; ".join(problems))
    return rates


def vehicle_config(
    scenario: Scenario,
    *,
    rates: dict[int, float],
    gcs_timeout_s: float | None,
    recharge_s: float | None,
    mission_end_action: MissionEndAction | None,
    firmware: Firmware | str,
    estimator_ready_s: float,
    kinematics: Kinematics | str,
    vehicle_options: Mapping[str, Any] | None,
) -> VehicleConfig:
    """Every vehicle's configuration: the scenario's UAV, the swarm's arguments, then
    ``vehicle_options`` by field name (an unknown name raises, listing the known ones)."""
    uav = scenario.uav
    cfg = VehicleConfig(
        speed_m_s=uav.speed_m_s,
        p_oper_w=uav.p_oper_w,
        p_comm_w=uav.p_comm_w,
        battery_j=uav.battery_j,
        low_battery_fraction=uav.low_battery_fraction,
        gcs_timeout_s=gcs_timeout_s,
        recharge_s=recharge_s,
        mission_end_action=mission_end_action,
        firmware=Firmware(firmware),
        estimator_ready_s=float(estimator_ready_s),
        kinematics=Kinematics(kinematics),
        stream_rates_hz=rates,
    )
    if vehicle_options:
        names = {f.name for f in dataclasses.fields(VehicleConfig)}
        bad = sorted(set(vehicle_options) - names)
        if bad:
            raise EmulatorError(f"vehicle_options: unknown {bad}; known: {sorted(names)}")
        cfg = dataclasses.replace(cfg, **dict(vehicle_options))
    return cfg


def load_signing_state(path: Path | None, *, enabled: bool) -> dict[str, Any]:
    """The signing timestamps saved in ``path`` by sysid (``{}`` without a file or signing);
    an unreadable file raises, naming it and the fix."""
    if path is None or not enabled or not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise EmulatorError(
            f"signing_state_file: cannot read {path}: {err}; delete it or fix it"
        ) from None
    return data if isinstance(data, dict) else {}


def save_signing_state(
    path: Path | None, *, enabled: bool, saved: dict[str, Any], records: dict[int, dict]
) -> None:
    """Write ``saved`` updated with each vehicle's ``records`` (by sysid) to ``path``
    atomically; a write error is logged, not raised (the swarm is stopping)."""
    if path is None or not enabled:
        return
    data = dict(saved)
    data.update({str(sysid): rec for sysid, rec in records.items()})
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        tmp.write_text(json.dumps(data), encoding="utf-8")
        tmp.replace(path)
    except OSError as err:
        log.warning("could not save signing timestamps to %s: %s", path, err)


def start_positions_m(
    scenario: Scenario, *, origin_lat_lon: tuple[float, float]
) -> NDArray[np.float64]:
    """Centre of each of the scenario's start cells in the emulator's frame, shape
    ``(n_starts, 2)`` as ``[east_m, north_m]`` from ``origin_lat_lon`` (the area's SW corner).

    The emulator flies in true east/north; a grid turned by ``area.heading_deg`` puts its cells
    elsewhere, so their centres go through WGS84 (:func:`sim.geo.cell_center_wgs84`, which
    turns) and back. With heading 0 the grid's own metres are used unchanged.
    """
    starts = scenario.start_cells()
    if float(scenario.area.heading_deg) % 360.0 == 0.0:
        return cell_centers_m(scenario)[[r * scenario.grid.cols + c for r, c in starts]]
    lat0, lon0 = origin_lat_lon
    lat, lon = cell_center_wgs84(
        np.array([r for r, _ in starts]),
        np.array([c for _, c in starts]),
        origin=GeoOrigin(lat0, lon0),
        scenario=scenario,
    )
    east, north = geodetic_to_local(lat, lon, origin_lat_deg=lat0, origin_lon_deg=lon0)
    return np.stack([east, north], axis=1)
