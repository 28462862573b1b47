"""Who is in the swarm: the join, leave, rejoin and finished rules, with no sockets.

:class:`VehicleRecord` is what the ground station knows of one vehicle (filled in by
:mod:`mavlink_bridge.telemetry`); :class:`Membership` holds the records and applies the rules,
publishing a :class:`~mavlink_bridge.events.SwarmEvent` for each change. Every method takes the
time ``now_s`` (monotonic seconds) as an argument, so the rules can be driven by a test clock:

- **join**: the first HEARTBEAT of a sysid whose type is a vehicle (not a GCS, camera, gimbal,
  ...) and whose autopilot is not ``MAV_AUTOPILOT_INVALID``;
- **leave**: heartbeat silent past ``heartbeat_timeout_s``; battery below
  ``low_battery_fraction``; an RTL or LAND mode that nobody asked for in the last 30 s and that is
  not the mission's own end;
- **rejoin**: a heartbeat after a loss; after a low battery, a battery back above the threshold
  (+5 %) and on the ground; after an uncommanded RTL/LAND, landed or given another mode;
- **finished**: MISSION_CURRENT in state COMPLETE, the last item reached, or landed and
  disarmed at the last item of a mission that ends with RTL or LAND.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.codec import VehicleLinkCounters
from mavlink_bridge.events import EventKind, LeaveReason, SwarmEvent
from mavlink_bridge.mission import Firmware, MavCmd, MissionItem
from mavlink_bridge.modes import FlightMode
from sim.mavlink_enums import Autopilot

__all__ = ["VehicleRecord", "Membership", "is_vehicle", "address_text", "COMMANDED_GRACE_S"]

log = logging.getLogger(__name__)
M = mavlink

#: a mode change within this long of our asking for it is ours, not the vehicle's own decision
COMMANDED_GRACE_S = 30.0
#: a vehicle back from a low battery needs this much above the threshold to rejoin
REJOIN_MARGIN = 0.05

_NON_VEHICLE_TYPES = frozenset(
    {
        M.MAV_TYPE_GCS,
        M.MAV_TYPE_ONBOARD_CONTROLLER,
        M.MAV_TYPE_GIMBAL,
        M.MAV_TYPE_ADSB,
        M.MAV_TYPE_CAMERA,
        M.MAV_TYPE_CHARGING_STATION,
        M.MAV_TYPE_FLARM,
        M.MAV_TYPE_SERVO,
        M.MAV_TYPE_ODID,
        M.MAV_TYPE_BATTERY,
        M.MAV_TYPE_PARACHUTE,
        M.MAV_TYPE_LOG,
        M.MAV_TYPE_OSD,
        M.MAV_TYPE_IMU,
        M.MAV_TYPE_GPS,
        M.MAV_TYPE_WINCH,
    }
)
_HOME_COMMANDS = frozenset({int(MavCmd.NAV_RETURN_TO_LAUNCH), int(MavCmd.NAV_LAND)})


def address_text(peer: Any) -> str:
    """A peer key as text: ``host:port`` for an address, else its ``str``."""
    if isinstance(peer, tuple) and len(peer) >= 2:
        return f"{peer[0]}:{peer[1]}"
    return str(peer)


def is_vehicle(mav_type: int, autopilot: int) -> bool:
    """Whether a HEARTBEAT of this ``MAV_TYPE`` and ``MAV_AUTOPILOT`` is a vehicle to fly."""
    return mav_type not in _NON_VEHICLE_TYPES and autopilot != Autopilot.INVALID


@dataclass
class VehicleRecord:
    """What the ground station knows of one vehicle (mutable; snapshots are
    :class:`~mavlink_bridge.state.VehicleState`)."""

    sysid: int
    compid: int
    first_seen_s: float
    last_heartbeat_s: float
    firmware: Firmware | None = None
    vehicle_type: int = 0
    base_mode: int = 0
    custom_mode: int = 0
    mode: FlightMode = FlightMode.UNKNOWN
    armed: bool = False
    system_status: int = 0
    lat_deg: float | None = None
    lon_deg: float | None = None
    relative_altitude_m: float | None = None
    amsl_m: float | None = None
    ground_speed_m_s: float | None = None
    heading_deg: float | None = None
    cell: tuple[int, int] | None = None
    battery_fraction: float | None = None
    battery_voltage_v: float | None = None
    mission: list[MissionItem] | None = None
    mission_cells: dict[int, tuple[int, int]] = field(default_factory=dict)
    mission_current: int | None = None
    mission_current_s: float = -1e9  #: when the last MISSION_CURRENT came
    reached_s: dict[int, float] = field(default_factory=dict)  #: seq -> when it was last reached
    gps_fix_type: int | None = None  #: GPS_RAW_INT.fix_type (None: no GPS reported)
    sensors_present: int | None = None  #: SYS_STATUS onboard_control_sensors_present
    sensors_health: int | None = None  #: SYS_STATUS onboard_control_sensors_health
    prearm_text: str | None = None  #: the last reason given for refusing to arm
    mission_reached: int | None = None
    mission_finished: bool = False
    reached_seqs: set[int] = field(default_factory=set)
    cells_visited: list[tuple[int, int]] = field(default_factory=list)
    lost: bool = False
    left_reason: LeaveReason | None = None
    commanded: dict[FlightMode, float] = field(default_factory=dict)
    msgs: int = 0  #: messages acted on
    lost_msgs: int = 0  #: gaps in its packet sequence numbers
    #: the source address of its first heartbeat: only what comes from there is used
    peer: Any = None
    #: other addresses that sent messages with its system id (refused; bounded)
    foreign_peers: set[Any] = field(default_factory=set)
    counters: VehicleLinkCounters = field(default_factory=VehicleLinkCounters)
    last_seq: dict[int, int] = field(default_factory=dict)
    rate_count: int = 0
    rate_t0_s: float = 0.0
    rate_msgs_per_s: float = 0.0
    statustext: list[str] = field(default_factory=list)
    stream_requests: int = 0
    stream_request_s: float = -1e9
    mission_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    command_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    mission_inbox: asyncio.Queue | None = None
    command_inbox: asyncio.Queue | None = None

    @property
    def mission_ends_home(self) -> bool:
        """Whether our mission's last item brings the vehicle down (RTL or LAND)."""
        m = self.mission
        return m is not None and len(m) > 0 and int(m[-1].command) in _HOME_COMMANDS


class Membership:
    """The swarm's membership rules over :class:`VehicleRecord` s (see the module docstring).

    :param publish: called with each :class:`SwarmEvent`.
    :param heartbeat_timeout_s: a vehicle silent this long has left.
    :param low_battery_fraction: below this a vehicle leaves.
    """

    def __init__(
        self,
        *,
        publish: Callable[[SwarmEvent], None],
        heartbeat_timeout_s: float,
        low_battery_fraction: float,
    ) -> None:
        self.publish = publish
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.low_battery_fraction = low_battery_fraction
        self.records: dict[int, VehicleRecord] = {}
        self.visits: dict[tuple[int, int], int] = {}
        #: vehicles declared lost for a silent heartbeat, since the start (``/metrics``)
        self.heartbeat_losses = 0

    # ---- join and heartbeats -----------------------------------------------------------------

    def join(
        self,
        *,
        sysid: int,
        compid: int,
        mav_type: int,
        autopilot: int,
        now_s: float,
        peer: Any = None,
    ) -> VehicleRecord | None:
        """A first heartbeat (from ``peer``, the address the vehicle is pinned to): the new
        record, or ``None`` if it is not a vehicle."""
        if not is_vehicle(mav_type, autopilot):
            return None
        v = VehicleRecord(
            sysid=sysid,
            compid=compid,
            first_seen_s=now_s,
            last_heartbeat_s=now_s,
            rate_t0_s=now_s,
            peer=peer,
        )
        v.firmware = Firmware.from_autopilot(autopilot)
        self.records[sysid] = v
        self.publish(
            SwarmEvent(
                EventKind.JOINED,
                sysid,
                now_s,
                detail={
                    "firmware": v.firmware.value if v.firmware else None,
                    "vehicle_type": int(mav_type),
                },
            )
        )
        return v

    def heartbeat(self, v: VehicleRecord, *, old_mode: FlightMode, now_s: float) -> None:
        """After a heartbeat updated ``v`` (``old_mode``: its mode before)."""
        v.last_heartbeat_s = now_s
        if v.mode is not old_mode:
            self.mode_changed(v, old_mode, v.mode, now_s)
        if v.lost:
            v.lost = False
            if v.left_reason is LeaveReason.HEARTBEAT_LOST:
                v.left_reason = None
                self.publish(
                    SwarmEvent(EventKind.REJOINED, v.sysid, now_s, LeaveReason.HEARTBEAT_LOST)
                )
        self.check_rejoin(v, now_s)
        if (
            not v.armed
            and v.mission
            and not v.mission_finished
            and v.mission_current == len(v.mission) - 1
            and v.mission_ends_home
            and v.mission_reached is not None
        ):
            self.finish(v, now_s)

    def watch(self, now_s: float) -> None:
        """The heartbeat watch: a vehicle silent past the timeout has left."""
        for v in list(self.records.values()):
            if not v.lost and now_s - v.last_heartbeat_s > self.heartbeat_timeout_s:
                v.lost = True
                self.heartbeat_losses += 1
                if v.left_reason is None:
                    self.leave(
                        v,
                        LeaveReason.HEARTBEAT_LOST,
                        now_s,
                        silent_s=round(now_s - v.last_heartbeat_s, 3),
                    )
                # a vehicle that left for another reason (low battery: a silent battery swap)
                # keeps it, and rejoins on that reason's terms

    def mode_changed(
        self, v: VehicleRecord, old: FlightMode, new: FlightMode, now_s: float
    ) -> None:
        log.info(
            "vehicle %d mode %s -> %s (armed %s, mission item %s)",
            v.sysid,
            old.value,
            new.value,
            v.armed,
            v.mission_current,
        )
        if new not in (FlightMode.RTL, FlightMode.LAND) or old is FlightMode.UNKNOWN:
            return
        asked = v.commanded.get(new)
        if asked is not None and now_s - asked < COMMANDED_GRACE_S:
            return
        if self._own_end(v):
            # the mission's own end: PX4 flies a NAV_RETURN_TO_LAUNCH item by switching to
            # AUTO.RTL, and reports neither MISSION_ITEM_REACHED of that item nor a complete
            # mission_state; its route is done, so the mission is finished here
            if v.armed and not v.mission_finished:
                self.finish(v, now_s)
            return
        if not v.armed:
            return  # on the ground: nothing to leave
        reason = (
            LeaveReason.UNCOMMANDED_RTL if new is FlightMode.RTL else LeaveReason.UNCOMMANDED_LAND
        )
        if v.left_reason is LeaveReason.HEARTBEAT_LOST:
            # back from a link loss flying home on its own (GCS-loss failsafe): still out of the
            # swarm, now for this reason; it rejoins once it has landed or is given a mode
            log.info("vehicle %d is back on the link in %s, not asked for", v.sysid, new.value)
            v.left_reason = reason
            return
        if v.left_reason is not None:
            return
        self.leave(v, reason, now_s, mode=new.value)

    @staticmethod
    def _own_end(v: VehicleRecord) -> bool:
        """Whether the vehicle's RTL or LAND is the last item of ``v``'s own mission: its current item
        is that last item, or -- its MISSION_CURRENT can come after the heartbeat that shows the
        new mode -- the vehicle has reached the waypoint just before it, the last one."""
        m = v.mission
        if not m or not v.mission_ends_home:
            return False
        last = len(m) - 1
        if v.mission_current is not None and v.mission_current >= last:
            return True
        return last >= 1 and v.mission_reached == last - 1 and v.mission_current == last - 1

    #: foreign addresses remembered per vehicle (each reported once); beyond, only counted
    FOREIGN_PEERS_KEPT = 16

    def foreign_address(self, v: VehicleRecord, peer: Any, now_s: float) -> None:
        """A message with ``v``'s system id from ``peer``, not the address it is pinned to:
        dropped (counted in ``v.counters.dropped``); the first from each address is an
        :attr:`~mavlink_bridge.events.EventKind.ADDRESS_REFUSED` event."""
        v.counters.dropped += 1
        if peer in v.foreign_peers or len(v.foreign_peers) >= self.FOREIGN_PEERS_KEPT:
            return
        v.foreign_peers.add(peer)
        log.warning(
            "vehicle %d is pinned to %s; refused its system id from %s", v.sysid, v.peer, peer
        )
        self.publish(
            SwarmEvent(
                EventKind.ADDRESS_REFUSED,
                v.sysid,
                now_s,
                detail={"pinned": address_text(v.peer), "refused": address_text(peer)},
            )
        )

    # ---- leave and rejoin --------------------------------------------------------------------

    def leave(self, v: VehicleRecord, reason: LeaveReason, now_s: float, **detail: Any) -> None:
        v.left_reason = reason
        self.publish(SwarmEvent(EventKind.LEFT, v.sysid, now_s, reason, detail=detail))

    def check_rejoin(self, v: VehicleRecord, now_s: float) -> None:
        r = v.left_reason
        if r is None or r is LeaveReason.HEARTBEAT_LOST:
            return
        battery_ok = (
            v.battery_fraction is None
            or v.battery_fraction >= self.low_battery_fraction + REJOIN_MARGIN
        )
        if r is LeaveReason.LOW_BATTERY and not battery_ok:
            return
        if not battery_ok or (v.armed and v.mode in (FlightMode.RTL, FlightMode.LAND)):
            return  # still flying home, or landing
        if r is LeaveReason.LOW_BATTERY and v.armed:
            return
        v.left_reason = None
        self.publish(SwarmEvent(EventKind.REJOINED, v.sysid, now_s, r))

    def battery(self, v: VehicleRecord, fraction: float, now_s: float) -> None:
        v.battery_fraction = fraction
        if fraction < self.low_battery_fraction and v.left_reason is None and not v.lost:
            self.leave(v, LeaveReason.LOW_BATTERY, now_s, battery_fraction=fraction)
        elif v.left_reason is LeaveReason.LOW_BATTERY:
            self.check_rejoin(v, now_s)

    # ---- mission progress --------------------------------------------------------------------

    def mission_current(self, v: VehicleRecord, seq: int, mission_state: int, now_s: float) -> None:
        v.mission_current = seq
        v.mission_current_s = now_s
        if not v.mission or v.mission_finished:
            return
        if mission_state == M.MISSION_STATE_COMPLETE:
            self.finish(v, now_s)
            return
        last = len(v.mission) - 1
        if (
            v.armed
            and seq == last
            and int(v.mission[last].command) == MavCmd.NAV_RETURN_TO_LAUNCH
            and last - 1 in v.reached_seqs
        ):
            # the route is flown and the vehicle flies the mission's own RTL: neither PX4 (in
            # AUTO.RTL) nor ArduCopter (in AUTO) reports that item reached before it has
            # landed, and neither fills mission_state
            self.finish(v, now_s)

    def item_reached(self, v: VehicleRecord, seq: int, now_s: float) -> None:
        v.mission_reached = seq
        v.reached_s[seq] = now_s
        if seq in v.reached_seqs:
            return
        v.reached_seqs.add(seq)
        cell = v.mission_cells.get(seq)
        if cell is not None:
            v.cells_visited.append(cell)
            self.visits[cell] = self.visits.get(cell, 0) + 1
        if v.mission and seq == len(v.mission) - 1 and not v.mission_finished:
            self.finish(v, now_s)

    def finish(self, v: VehicleRecord, now_s: float) -> None:
        v.mission_finished = True
        self.publish(
            SwarmEvent(
                EventKind.MISSION_FINISHED,
                v.sysid,
                now_s,
                detail={"items": len(v.mission or ()), "cells_visited": len(v.cells_visited)},
            )
        )

    def new_flight(self, v: VehicleRecord) -> None:
        """A mission (re)started: its waypoints count as visits again."""
        v.mission_finished = False
        v.reached_seqs.clear()
        v.mission_reached = None
