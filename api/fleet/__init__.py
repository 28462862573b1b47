"""The vehicles as the control center sees them: one small interface (``interface``: ``Fleet``,
``NullFleet`` for REST tests, ``VehicleView``), its MAVLink implementation over
:mod:`mavlink_bridge` (``bridge``) and each vehicle's mission frame (``frames``)."""

from api.fleet.interface import (
    ARM_READY_TIMEOUT_S,
    Fleet,
    FleetEvent,
    FleetEventKind,
    NullFleet,
    VehicleView,
)

__all__ = [
    "ARM_READY_TIMEOUT_S",
    "Fleet",
    "FleetEvent",
    "FleetEventKind",
    "NullFleet",
    "VehicleView",
]
