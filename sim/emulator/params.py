"""The parameter protocol of one emulated vehicle: PARAM_REQUEST_LIST/READ/SET over the few PX4
parameters it keeps (:func:`sim.emulator.fleet_arrays.default_params`), shown under each firmware's
own names and units (:meth:`sim.emulator.firmware.Personality.wire_param`)."""

from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.types import LandedState
from sim.emulator.vehicle_core import VehicleCore

log = logging.getLogger(__name__)
M = mavlink


class ParamServer(VehicleCore):
    """Parameters (a part of :class:`~sim.emulator.vehicle.Vehicle`).

    Parameters are stored under PX4's names in PX4's units (``self.params``); on the wire each
    personality shows its own names and units. Uses ``params``, ``fw``, ``enc``, ``send``, and
    for a live MPC_XY_CRUISE ``cruise_m_s``, ``fleet``, ``slot`` and ``landed_state``.
    """

    def _wire_names(self) -> list[str]:
        return [name for k in self.params if (name := self.fw.wire_param(k)[0])]

    def _internal_name(self, wire: str) -> str | None:
        for k in self.params:
            if self.fw.wire_param(k)[0] == wire:
                return k
        return None

    def _on_param_request_list(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        names = self._wire_names()
        for i, name in enumerate(names):
            self._send_param(name, i, len(names))

    def _on_param_request_read(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        names = self._wire_names()
        pid = (
            msg.param_id.decode("ascii", "replace")
            if isinstance(msg.param_id, bytes)
            else str(msg.param_id)
        )
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index], msg.param_index, len(names))
        elif pid in names:
            self._send_param(pid, names.index(pid), len(names))

    def _on_param_set(self, msg: mavlink.MAVLink_message, wall_s: float) -> None:
        pid = (
            msg.param_id.decode("ascii", "replace")
            if isinstance(msg.param_id, bytes)
            else str(msg.param_id)
        )
        key = self._internal_name(pid)
        if key is not None and math.isfinite(msg.param_value):
            value = float(msg.param_value) / self.fw.wire_param(key)[1]
            self.params[key] = value
            if key == "MPC_XY_CRUISE" and value > 0:
                self.cruise_m_s = value
                if self.landed_state is not LandedState.TAKEOFF:
                    self.fleet.h_speed_m_s[self.slot] = self.cruise_m_s
            names = self._wire_names()
            self._send_param(pid, names.index(pid), len(names))

    def _send_param(self, wire: str, index: int, count: int) -> None:
        key = self._internal_name(wire)
        assert key is not None
        value = self.params[key] * self.fw.wire_param(key)[1]
        self.send(
            self.enc.param_value_encode(
                wire.encode("ascii"), value, M.MAV_PARAM_TYPE_REAL32, count, index
            )
        )
