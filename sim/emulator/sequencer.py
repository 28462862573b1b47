"""The mission sequencer of one emulated vehicle: the current item, stepping over DO items,
flying to each navigation item and holding there, a mission replaced in flight (each
firmware's way), MISSION_SET_CURRENT, and the mission's end."""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.fleet_arrays import (
    ALT_ACCEPT_M,
    TOUCHDOWN_M,
    NavState,
)
from sim.emulator.kinematics import geodetic_to_local
from sim.emulator.mission_protocol import NAV_COMMANDS
from sim.emulator.types import FlightMode, LandedState, MissionEndAction, MissionItem
from sim.emulator.vehicle_core import VehicleCore
from sim.mavlink_enums import MavCmd, MavFrame

log = logging.getLogger(__name__)
M = mavlink


class MissionSequencer(VehicleCore):
    """Mission items in flight (a part of :class:`~sim.emulator.vehicle.Vehicle`).

    Owns ``current_seq``, ``reached``, ``mission_finished`` and the navigator state
    (``_nav``, ``_item``, ``_hold_until_s``, ``_jumps_left``); reads the uploaded items from
    ``mission`` (:class:`~sim.emulator.mission_protocol.MissionProtocol`).
    """

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: fly from ``seq`` (ArduCopter: seq 0
        is home, so 0 means its first item); restarts a finished mission flown in AUTO."""
        n = len(self.mission.mission)
        if not 0 <= seq < n:
            return False
        if seq < self.fw.first_seq < n:
            seq = self.fw.first_seq
        self.current_seq = seq
        self.mission_finished = False
        if seq == 0:
            self.reached.clear()
            self._jumps_left.clear()
        if self.mode is FlightMode.MISSION and self.armed:
            self._begin_item(seq)
        self.send_mission_current()
        return True

    def _mission_changed(self) -> None:
        # PX4 takes a new mission as valid only after its navigator has checked it
        self.mission_checked_sim_s = self.sim_s + self.fw.mission_check_s
        if (
            self.fw.keeps_index_on_mission_change
            and self.mode is FlightMode.MISSION
            and self.armed
            and not self.mission_finished
        ):
            # ArduCopter: re-read the command at the current index of the new mission; the
            # items before it are never flown (set the current item to fly them)
            self.statustext("Auto mission changed, restarted command")
            self._jumps_left.clear()
            self._item = None
            self._nav = NavState.IDLE
            self._begin_item(self.current_seq)
            return
        self.current_seq = 0
        self.reached.clear()
        self._jumps_left.clear()
        self.mission_finished = False
        self._item = None
        self._nav = NavState.IDLE
        if self.mode is FlightMode.MISSION and self.armed:
            if self.mission.mission:
                self._begin_item(0)
            else:
                self.enter_mode(FlightMode.HOLD)
        self.send_mission_current()

    def _item_target(self, it: MissionItem) -> NDArray[np.float64]:
        pos = self.fleet.pos_m[self.slot]
        if it.x == 0 and it.y == 0 and it.command in (MavCmd.NAV_TAKEOFF, MavCmd.NAV_LAND):
            e, n = pos[0], pos[1]
        else:
            e, n = geodetic_to_local(
                it.x * 1e-7,
                it.y * 1e-7,
                origin_lat_deg=self.origin[0],
                origin_lon_deg=self.origin[1],
            )
        z = it.z
        if it.frame in (MavFrame.GLOBAL, MavFrame.GLOBAL_INT):
            z = it.z - self.cfg.home_amsl_m
        return np.array([float(e), float(n), max(0.0, float(z))])

    def _begin_item(self, seq: int) -> None:
        """Make ``seq`` the active item: step over non-navigation items, start flying the next
        navigation item, or finish the mission."""
        items = self.mission.mission
        f, s = self.fleet, self.slot
        seq = max(seq, self.fw.first_seq)
        for _ in range(len(items) + 1):  # bounded: DO_JUMP cannot loop us here forever
            if seq >= len(items):
                self._finish_mission()
                return
            it = items[seq]
            if it.command in NAV_COMMANDS:
                break
            self._reach(seq)
            if it.command == MavCmd.DO_JUMP:
                left = self._jumps_left.setdefault(seq, int(it.param2))
                if left != 0:
                    self._jumps_left[seq] = left - 1 if left > 0 else left
                    seq = int(it.param1)
                    continue
            elif it.command == MavCmd.DO_CHANGE_SPEED and it.param2 > 0:
                self.cruise_m_s = it.param2
                f.h_speed_m_s[s] = it.param2
            seq += 1
        else:
            self._finish_mission()
            return
        self.current_seq = seq
        self._item = it
        self.send_mission_current()
        if it.command == MavCmd.NAV_RETURN_TO_LAUNCH:
            # neither firmware reports this item with MISSION_ITEM_REACHED
            self.reached.append(seq)
            self.mission_finished = seq == len(items) - 1
            if self.fw.rtl_item_in_auto:
                self._start_rtl()  # ArduCopter: flown in AUTO, "Mission: N RTL"
                self._nav = NavState.RETURN
                self.statustext(f"Mission: {seq} RTL")
            else:
                self.enter_mode(FlightMode.RTL)  # PX4: AUTO.RTL
            return
        target = self._item_target(it)
        if it.command == MavCmd.NAV_TAKEOFF:
            target[2] = max(target[2], 1.0)
            if self.landed_state is LandedState.ON_GROUND:
                target[:2] = f.pos_m[s, :2]
        elif it.command == MavCmd.NAV_LAND:
            target[2] = max(f.pos_m[s, 2], 1.0)  # fly there first, then descend
        if self.landed_state is LandedState.ON_GROUND and target[2] > 0:
            self.landed_state = LandedState.TAKEOFF
        f.target_m[s] = target
        self._nav = NavState.GOTO

    def _reach(self, seq: int) -> None:
        self.reached.append(seq)
        self.send(self.enc.mission_item_reached_encode(seq))

    def _finish_mission(self) -> None:
        self.mission_finished = True
        self._nav = NavState.IDLE
        self._item = None
        self.current_seq = max(0, len(self.mission.mission) - 1)
        self.send_mission_current()
        self.statustext("Mission finished")
        action = self.cfg.mission_end_action or self.fw.mission_end
        if self.landed_state is LandedState.ON_GROUND:
            self.enter_mode(FlightMode.HOLD)
        elif action is MissionEndAction.HOLD and self.fw.hovers_in_auto:
            self.fleet.target_m[self.slot] = self.fleet.pos_m[self.slot]  # hovers, still in AUTO
        elif action is MissionEndAction.RTL:
            self.enter_mode(FlightMode.RTL)
        elif action is MissionEndAction.LAND:
            self.enter_mode(FlightMode.LAND)
        else:
            self.enter_mode(FlightMode.HOLD)

    def _mission_step(self, dist_h_m: float, dz_m: float, z: float, sim_s: float) -> None:
        it = self._item
        if it is None:
            return
        f, s = self.fleet, self.slot
        if self._nav is NavState.GOTO:
            radius = self.params["NAV_ACC_RAD"]
            if it.command == MavCmd.NAV_WAYPOINT and it.param2 > 0:
                radius = it.param2
            if dist_h_m <= radius and abs(dz_m) <= ALT_ACCEPT_M:
                if it.command == MavCmd.NAV_LAND:
                    self._nav = NavState.DESCEND
                    self.landed_state = LandedState.LANDING
                    f.target_m[s, 2] = 0.0
                    return
                self._reach(it.seq)
                hold = 0.0
                if it.command in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_LOITER_TIME):
                    hold = max(0.0, it.param1)
                elif it.command == MavCmd.NAV_LOITER_UNLIM:
                    hold = math.inf
                if hold > 0:
                    self._nav = NavState.HOLD
                    self._hold_until_s = sim_s + hold
                    f.collecting[s] = True
                else:
                    self._advance()
        elif self._nav is NavState.HOLD:
            if sim_s >= self._hold_until_s:
                f.collecting[s] = False
                self._advance()
        elif self._nav is NavState.DESCEND and z <= TOUCHDOWN_M:
            self._reach(it.seq)
            self.mission_finished = True
            self._item = None
            self._nav = NavState.IDLE
            self.touchdown()

    def _advance(self) -> None:
        self._begin_item(self.current_seq + 1)
