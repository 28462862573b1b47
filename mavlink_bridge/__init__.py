"""The ground-station bridge: planner plans -> MAVLink missions -> vehicles, and telemetry ->
swarm state and join/leave events.

=========================  ===================================================================
module                     what it holds
=========================  ===================================================================
``geodesy``                grid cell <-> WGS84 (origin: the area's SW corner), over :mod:`sim.geo`
``safety``                 fence and distance-from-home checks before upload; fence missions
``bundle``                 a mission's GeoJSON, KML and QGC/Mission Planner bundle
``mission``                ``MissionItem``, ``build_mission`` (PX4 / ArduPilot conventions),
                           ``validate_mission``
``formats``                QGroundControl ``.plan`` and Mission Planner ``.waypoints``
``transport``              connection URLs (MAVSDK and pymavlink forms); UDP, TCP, serial
``link``                   ``GroundStation``: heartbeat, watch, telemetry, commands, events
``transfer``               mission upload / download / clear with the spec's timeouts
``state``, ``events``      ``VehicleState`` / ``SwarmSnapshot``; ``SwarmEvent`` and its hub
``signing``                MAVLink 2 signing key, link id and persisted timestamp
``interop``                MAVSDK as a second, independent ground station
``cli``                    ``swarmplan mission ...`` and ``swarmplan vehicles``
=========================  ===================================================================

**Why pymavlink for the link, and MAVSDK beside it.** The bridge is one ground station for a
whole swarm on one link. pymavlink is a message codec with no policy of its own: one parser
and one encoder serve every sysid on a socket, every wait carries the timeout we choose (the
mission protocol's 1.5 s / 0.25 s / 5 retries, a 2.5 s heartbeat watch for "left" events),
error ACKs surface with their exact ``MAV_MISSION_RESULT`` code and item, ``MISSION_REQUEST``
and ``MISSION_REQUEST_INT`` are answered alike, and it runs inside our asyncio loop so the
telemetry path costs little more than pymavlink's parse (see ``swarmplan bench bridge``).
MAVSDK 4 (a ctypes binding of the C++ library) is a complete ground station of its own with
fixed policies: its own sysid (245) unless configured, its own timeouts and retries, threads
that call back into Python, and a ``Mission`` plugin that does not support ArduPilot; one
process-wide instance per link. It is used where an independent implementation is worth most:
:mod:`mavlink_bridge.interop` lists the systems on a link (``swarmplan vehicles --backend
mavsdk``) and downloads missions and parses QGroundControl plans with ``MissionRaw``, which
the tests use to cross-check our uploads and files against MAVSDK's reading of them.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "GeoOrigin",
    "MissionItem",
    "Firmware",
    "MissionEnd",
    "MavCmd",
    "build_mission",
    "build_missions",
    "validate_mission",
    "missions_equal",
    "read_mission_file",
    "write_mission_file",
    "GroundStation",
    "TransferTimeouts",
    "SigningConfig",
    "FlightMode",
    "VehicleState",
    "SwarmSnapshot",
    "SwarmEvent",
    "EventKind",
    "LeaveReason",
]

_WHERE = {
    "GeoOrigin": "geodesy",
    "MissionItem": "mission",
    "Firmware": "mission",
    "MissionEnd": "mission",
    "MavCmd": "mission",
    "build_mission": "mission",
    "build_missions": "mission",
    "validate_mission": "mission",
    "missions_equal": "mission",
    "read_mission_file": "formats",
    "write_mission_file": "formats",
    "GroundStation": "link",
    "TransferTimeouts": "link",
    "SigningConfig": "signing",
    "FlightMode": "modes",
    "VehicleState": "state",
    "SwarmSnapshot": "state",
    "SwarmEvent": "events",
    "EventKind": "events",
    "LeaveReason": "events",
}


def __getattr__(name: str) -> Any:  # lazy: `import mavlink_bridge` stays cheap for the CLI
    mod = _WHERE.get(name)
    if mod is None:
        raise AttributeError(f"module 'mavlink_bridge' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"mavlink_bridge.{mod}"), name)
