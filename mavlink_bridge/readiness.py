"""Whether a vehicle is ready to arm, from its own reports, with no sockets.

ArduCopter refuses to arm until its EKF has a position ("Arm: Need Position Estimate") some
seconds after the first GLOBAL_POSITION_INT; PX4 likewise until its estimator has a global
position. :func:`readiness` reads what the vehicle itself says, in this order:

1. it is on the link and in the swarm;
2. ``SYS_STATUS``: the ``MAV_SYS_STATUS_PREARM_CHECK`` bit, where the vehicle reports it as
   present, must be healthy (the last ``PreArm:``/``Arm:``/``Preflight Fail`` STATUSTEXT is the
   reason given);
3. ``GPS_RAW_INT``: a 3D fix or better, where GPS is reported at all;
4. a position estimate: ``GLOBAL_POSITION_INT`` away from (0, 0), which ArduPilot sends before
   its EKF has an origin;
5. a battery above the low-battery threshold.

EKF_STATUS_REPORT is an ArduPilot-dialect message; the bridge decodes the common dialect, where
the pre-arm bit and the GPS fix say the same.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.membership import VehicleRecord

__all__ = ["Readiness", "readiness", "position_estimated", "is_prearm_text"]

M = mavlink

_PREARM_PREFIXES = ("prearm", "arm:", "preflight fail", "arming denied")


def is_prearm_text(text: str) -> bool:
    """Whether a STATUSTEXT is a reason given for refusing to arm."""
    return text.strip().lower().startswith(_PREARM_PREFIXES)


@dataclass(frozen=True)
class Readiness:
    """:param ready: the vehicle may be armed. :param reason: why not (``None`` when ready)."""

    ready: bool
    reason: str | None = None


def position_estimated(v: VehicleRecord) -> bool:
    """Whether the vehicle reports a position estimate (not 0, 0, and a 3D fix where GPS is
    reported)."""
    if v.lat_deg is None or v.lon_deg is None or (v.lat_deg == 0.0 and v.lon_deg == 0.0):
        return False
    return v.gps_fix_type is None or v.gps_fix_type >= M.GPS_FIX_TYPE_3D_FIX


def readiness(v: VehicleRecord, *, low_battery_fraction: float) -> Readiness:
    """Whether ``v`` is ready to arm, and if not, why (see the module docstring)."""
    if v.lost:
        return Readiness(False, "no heartbeat")
    if v.left_reason is not None:
        return Readiness(False, f"out of the swarm ({v.left_reason.value})")
    text = f": {v.prearm_text}" if v.prearm_text else ""
    prearm = M.MAV_SYS_STATUS_PREARM_CHECK
    if (
        v.sensors_present is not None
        and v.sensors_present & prearm
        and not (v.sensors_health or 0) & prearm
    ):
        return Readiness(False, f"pre-arm checks failing{text}")
    if v.gps_fix_type is not None and v.gps_fix_type < M.GPS_FIX_TYPE_3D_FIX:
        return Readiness(False, f"no 3D GPS fix (fix type {v.gps_fix_type}){text}")
    if not position_estimated(v):
        return Readiness(False, f"no position estimate{text}")
    if v.battery_fraction is not None and v.battery_fraction < low_battery_fraction:
        return Readiness(False, f"battery low ({v.battery_fraction:.0%})")
    return Readiness(True)
