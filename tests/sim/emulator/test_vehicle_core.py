"""The contract of the vehicle's parts (sim/emulator/vehicle_core.py): every call one part makes
of another is implemented exactly once, by a part or the front, never left to the base's stub."""

from __future__ import annotations

import inspect

from sim.emulator.flight import FlightModes
from sim.emulator.params import ParamServer
from sim.emulator.sequencer import MissionSequencer
from sim.emulator.vehicle import Vehicle
from sim.emulator.vehicle_core import VehicleCore
from sim.emulator.vehicle_io import VehicleIO

PARTS = (VehicleIO, ParamServer, FlightModes, MissionSequencer)


def _stubs() -> list[str]:
    return [
        name
        for name, fn in vars(VehicleCore).items()
        if inspect.isfunction(fn) and "raise NotImplementedError" in inspect.getsource(fn)
    ]


def test_every_stub_is_implemented_once():
    stubs = _stubs()
    assert {"send", "enter_mode", "set_current", "_boot"} <= set(stubs)
    for name in stubs:
        owners = [c.__name__ for c in (*PARTS, Vehicle) if name in vars(c)]
        assert len(owners) == 1, f"{name}: implemented by {owners or 'nobody'}"
        resolved = next(c for c in Vehicle.__mro__ if name in vars(c))
        assert resolved is not VehicleCore, name


def test_every_part_builds_on_the_state_and_not_on_the_front():
    for part in PARTS:
        assert issubclass(part, VehicleCore) and not issubclass(part, Vehicle)
    assert Vehicle.__mro__[-2] is VehicleCore  # the base comes last: parts override its stubs


def test_stub_signatures_match_their_implementations():
    for name in _stubs():
        impl = next(c for c in Vehicle.__mro__ if name in vars(c))
        want = inspect.signature(vars(VehicleCore)[name])
        got = inspect.signature(vars(impl)[name])
        assert list(got.parameters) == list(want.parameters), (name, impl.__name__)
