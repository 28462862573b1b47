"""A kinematic MAVLink 2 UAV swarm emulator that real ground stations accept as PX4 vehicles.

N quadrotors in one process, each with its own sysid (1..N) and UDP port, speaking MAVLink 2
like PX4 multi-vehicle SITL: vehicle ``sysid`` listens on ``base_port + sysid - 1`` (14540,
14541, ...) and sends to the ground station at ``gcs_host:gcs_port`` (14550) and to every
address that has written to it. They fly the paper's kinematics (speed V, eq. 12 energy
against ``battery_j``) and fail the way real links and vehicles fail, on request.

Python API (thread form; every call is thread-safe and bounded in time)::

    from sim.emulator import EmulatorSwarm, Fault

    with EmulatorSwarm(n_vehicles=7, base_port=0, gcs_port=14550, speedup=20.0) as swarm:
        swarm.ports                     # {sysid: udp_port}; base_port=0 picks free ports
        sysid = swarm.add_vehicle()     # a join at run time: next sysid, its own port
        swarm.kill(3)                   # vehicle 3 vanishes (socket closed, no heartbeats)
        swarm.inject(2, Fault.packet_loss(30))      # or Fault(duplicate_pct=..., reorder_pct=...)
        swarm.inject(2, Fault.corruption(20))       # bad CRCs, truncated frames, garbage to the GCS
        swarm.inject(None, Fault.link_cut(5.0))     # every vehicle, 5 wall-clock seconds
        swarm.inject(4, Fault.battery_failure(0.1)) # charge to 10 %: low-battery RTL
        swarm.inject(2, Fault.clear())
        s = swarm.vehicle_state(1)      # VehicleSnapshot: lat_deg, lon_deg, relative_altitude_m,
                                        # armed, mode (FlightMode), battery_fraction,
                                        # mission_items, current_seq, reached_seqs, landed,
                                        # phase (VehiclePhase), counters (LinkCounters: bad_crc,
                                        # garbage_bytes, truncated_frames, unsigned, forged,
                                        # replayed, ...)
        swarm.wait_until(1, lambda s: s.landed, timeout_s=10)   # polls; EmulatorTimeoutError
        swarm.states()                  # {sysid: VehicleSnapshot} of every vehicle ever

    swarm = EmulatorSwarm(3).start(); ...; swarm.stop()   # without ``with``
    await swarm.astart(); ...; await swarm.astop()         # on the caller's asyncio loop
    async with EmulatorSwarm(3) as swarm:
        await swarm.await_until(1, lambda s: s.armed, timeout_s=5)

Constructor (keyword-only after ``n_vehicles``): ``base_port`` (0 = free ports),
``gcs_host``, ``gcs_port`` (``None``: only answer peers), ``bind_host`` ("127.0.0.1"),
``home_lat_lon`` (origin = SW corner of the scenario area; vehicle i starts at the centre of
start cell i), ``speedup``, ``scenario`` (Scenario, path or None), ``signing_key`` (32 bytes;
:func:`load_signing_key` reads a key file), ``signing_state_file`` (signing timestamps kept
across restarts), ``telemetry_hz`` (GLOBAL_POSITION_INT), ``gcs_timeout_s`` (GCS
heartbeat loss -> RTL),
``recharge_s`` (simulated; None = a low-battery vehicle never comes back), ``seed``,
``control_port`` (HTTP, see :mod:`sim.emulator.control_port`), ``stream_rates_hz``
(``{"BATTERY_STATUS": 2}``), ``mission_end_action`` (:class:`MissionEndAction`),
``vehicle_options`` (any :class:`VehicleConfig` field).

Clocks: flight, hold times, energy and recharging run on simulated time (``speedup`` x wall);
telemetry rates, mission-transfer timers, the GCS-loss timeout and link faults run on wall time.

Each vehicle, on the wire:

* HEARTBEAT 1 Hz (MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base_mode CUSTOM_MODE_ENABLED plus
  SAFETY_ARMED when armed, PX4 custom_mode AUTO.TAKEOFF/LOITER/MISSION/RTL/LAND,
  system_status STANDBY on the ground, ACTIVE in the air, CRITICAL on low battery);
  GLOBAL_POSITION_INT, SYS_STATUS, BATTERY_STATUS, GPS_RAW_INT, HOME_POSITION,
  EXTENDED_SYS_STATE, MISSION_CURRENT streams; ATTITUDE, VFR_HUD and AUTOPILOT_VERSION on
  request (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, REQUEST_AUTOPILOT_CAPABILITIES).
* Mission protocol, vehicle side (:mod:`sim.emulator.mission_protocol`): upload with
  MISSION_REQUEST_INT (or legacy MISSION_REQUEST), download, clear, set current, fence and
  rally plans; invalid items rejected with the matching MAV_MISSION_RESULT; a stalled upload is
  cancelled after bounded retries and the previous mission is kept.
* COMMAND_LONG/COMMAND_INT answered with COMMAND_ACK: arm/disarm, NAV_TAKEOFF, MISSION_START,
  DO_SET_MODE, NAV_RETURN_TO_LAUNCH, NAV_LAND, DO_CHANGE_SPEED, DO_REPOSITION,
  DO_SET_MISSION_CURRENT, GET_HOME_POSITION; anything else gets MAV_RESULT_UNSUPPORTED.
  Messages for another ``target_system`` are ignored (and counted).
* Failsafes: low battery -> RTL, land, leave the swarm (off the link), rejoin after
  ``recharge_s`` with a full battery; GCS heartbeat loss -> RTL.
* With a signing key: outgoing packets signed; unsigned, forged and replayed packets dropped
  and counted. Garbage bytes, truncated frames and bad CRCs are counted and skipped.

Deliberate departures from PX4: point-mass kinematics without acceleration limits (stops
exactly on targets; ``kinematics="firmware"`` adds the firmware's acceleration, climb rate and
acceptance radius), positions through :mod:`sim.geo` (the product's one geodesy), home at 0 m AMSL by default (so PX4's
AMSL takeoff altitude equals the relative one), a handful of parameters only (MIS_TAKEOFF_ALT,
NAV_ACC_RAD, MPC_XY_CRUISE, ...), no auto-disarm on the ground, stream rates capped at half the tick rate (<= 50 Hz).

Command line: ``swarmplan emulate --vehicles N ...`` (:mod:`sim.emulator.cli`); a raw test
ground station: :mod:`sim.emulator.testing`; HTTP control port: :mod:`sim.emulator.control_port`.
"""

from __future__ import annotations

from sim.emulator.fleet_arrays import VehicleConfig
from sim.emulator.swarm import EmulatorSwarm, EmulatorTimeoutError
from sim.emulator.types import (
    EmulatorError,
    EmulatorNotRunningError,
    Fault,
    FlightMode,
    Kinematics,
    LandedState,
    LinkCounters,
    LinkDirection,
    MissionEndAction,
    MissionItem,
    SigningKeyError,
    UnknownVehicleError,
    VehiclePhase,
    VehicleSnapshot,
)
from sim.emulator.wire import load_signing_key

__all__ = [
    "EmulatorSwarm",
    "EmulatorError",
    "EmulatorNotRunningError",
    "EmulatorTimeoutError",
    "UnknownVehicleError",
    "SigningKeyError",
    "Fault",
    "FlightMode",
    "Kinematics",
    "LandedState",
    "LinkCounters",
    "LinkDirection",
    "MissionEndAction",
    "MissionItem",
    "VehicleConfig",
    "VehiclePhase",
    "VehicleSnapshot",
    "load_signing_key",
]
