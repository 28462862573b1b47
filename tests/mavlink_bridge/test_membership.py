"""The membership rules on a test clock, with no sockets: join, leave, rejoin, finished."""

from __future__ import annotations

from pymavlink.dialects.v20 import common as M

from mavlink_bridge.events import EventKind, LeaveReason
from mavlink_bridge.membership import Membership
from mavlink_bridge.mission import MavCmd, MissionItem
from mavlink_bridge.modes import FlightMode


def _membership():
    events = []
    return Membership(
        publish=events.append, heartbeat_timeout_s=2.0, low_battery_fraction=0.2
    ), events


def test_only_vehicles_join():
    ms, events = _membership()
    assert (
        ms.join(
            sysid=9, compid=190, mav_type=M.MAV_TYPE_GCS, autopilot=M.MAV_AUTOPILOT_INVALID, now_s=0
        )
        is None
    )
    assert (
        ms.join(
            sysid=8, compid=154, mav_type=M.MAV_TYPE_CAMERA, autopilot=M.MAV_AUTOPILOT_PX4, now_s=0
        )
        is None
    )
    v = ms.join(
        sysid=1,
        compid=1,
        mav_type=M.MAV_TYPE_QUADROTOR,
        autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA,
        now_s=0,
    )
    assert v is not None and v.firmware is not None and v.firmware.value == "ardupilot"
    assert [e.kind for e in events] == [EventKind.JOINED] and list(ms.records) == [1]


def test_heartbeat_loss_leaves_and_a_heartbeat_rejoins():
    ms, events = _membership()
    v = ms.join(
        sysid=1, compid=1, mav_type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_PX4, now_s=0
    )
    ms.watch(1.9)
    assert len(events) == 1
    ms.watch(2.1)
    assert (
        events[-1].kind is EventKind.LEFT
        and events[-1].reason is LeaveReason.HEARTBEAT_LOST
        and v.lost
    )
    assert ms.heartbeat_losses == 1
    ms.watch(2.5)  # still silent: counted once
    assert ms.heartbeat_losses == 1
    ms.heartbeat(v, old_mode=v.mode, now_s=3.0)
    assert events[-1].kind is EventKind.REJOINED and not v.lost and v.left_reason is None


def test_low_battery_leaves_and_rejoins_only_charged_and_on_the_ground():
    ms, events = _membership()
    v = ms.join(
        sysid=1, compid=1, mav_type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_PX4, now_s=0
    )
    v.armed = True
    ms.battery(v, 0.19, 1.0)
    assert events[-1].reason is LeaveReason.LOW_BATTERY
    ms.battery(v, 0.9, 2.0)  # still armed: flying home
    assert v.left_reason is LeaveReason.LOW_BATTERY
    v.armed = False
    ms.battery(v, 0.22, 3.0)  # under the margin
    assert v.left_reason is LeaveReason.LOW_BATTERY
    ms.battery(v, 0.26, 4.0)
    assert events[-1].kind is EventKind.REJOINED and v.left_reason is None


def test_uncommanded_rtl_leaves_but_a_commanded_one_does_not():
    ms, events = _membership()
    v = ms.join(
        sysid=1, compid=1, mav_type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_PX4, now_s=0
    )
    v.armed = True
    v.commanded[FlightMode.RTL] = 10.0
    ms.mode_changed(v, FlightMode.MISSION, FlightMode.RTL, 20.0)
    assert v.left_reason is None
    ms.mode_changed(v, FlightMode.MISSION, FlightMode.RTL, 50.0)
    assert v.left_reason is LeaveReason.UNCOMMANDED_RTL and events[-1].kind is EventKind.LEFT


def test_last_item_reached_finishes_and_counts_its_cell_once():
    ms, events = _membership()
    v = ms.join(
        sysid=1, compid=1, mav_type=M.MAV_TYPE_QUADROTOR, autopilot=M.MAV_AUTOPILOT_PX4, now_s=0
    )
    v.mission = [
        MissionItem(seq=k, command=MavCmd.NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        for k in range(3)
    ]
    v.mission_cells = {1: (0, 1)}
    ms.item_reached(v, 1, 1.0)
    ms.item_reached(v, 1, 1.1)
    assert ms.visits == {(0, 1): 1} and not v.mission_finished
    ms.item_reached(v, 2, 2.0)
    assert v.mission_finished and events[-1].kind is EventKind.MISSION_FINISHED
