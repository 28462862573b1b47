"""The flight state machine of one emulated vehicle: arming, the modes (hold, takeoff, land, RTL,
mission), the step after each kinematic update, touchdown, the battery failsafe, and leaving
the swarm to recharge and rejoining it."""

from __future__ import annotations

import logging

from pymavlink.dialects.v20 import common as mavlink

from sim.emulator.fleet_arrays import (
    ALT_ACCEPT_M,
    TOUCHDOWN_M,
    NavState,
    RtlStage,
)
from sim.emulator.types import FlightMode, LandedState, VehiclePhase
from sim.emulator.vehicle_core import VehicleCore
from sim.mavlink_enums import CommandResult

log = logging.getLogger(__name__)
M = mavlink


class FlightModes(VehicleCore):
    """Modes and failsafes (a part of :class:`~sim.emulator.vehicle.Vehicle`).

    Owns ``mode``, ``armed``, ``landed_state``, ``phase``, ``low_battery_rtl``,
    ``recharge_until_s`` and the RTL stage; moves the vehicle only by setting its row of
    ``fleet`` (targets and speeds). The mission items are sequenced by
    :class:`~sim.emulator.sequencer.MissionSequencer`.
    """

    def arm(self) -> int:
        if not self.armed and not self.estimator_ready:
            self.statustext(self.fw.not_ready_text, M.MAV_SEVERITY_CRITICAL)
            return self.fw.not_ready_result
        if self.phase is not VehiclePhase.ACTIVE:
            self.statustext("Arming denied: battery charging", M.MAV_SEVERITY_WARNING)
            return CommandResult.TEMPORARILY_REJECTED
        if self.battery_fraction <= self.cfg.low_battery_fraction:
            self.statustext("Arming denied: battery low", M.MAV_SEVERITY_WARNING)
            return CommandResult.TEMPORARILY_REJECTED
        if not self.armed:
            self.armed = True
            self.fleet.moving[self.slot] = True
            self.fleet.target_m[self.slot] = self.fleet.pos_m[self.slot]
            self.enter_mode(self.mode)
        return CommandResult.ACCEPTED

    def disarm(self) -> None:
        self.armed = False
        f, s = self.fleet, self.slot
        f.moving[s] = False
        f.collecting[s] = False
        if self.landed_state is not LandedState.ON_GROUND:  # forced disarm in the air: it falls
            f.pos_m[s, 2] = 0.0
            self.touchdown()

    def request_mode(self, mode: FlightMode) -> int:
        if mode is FlightMode.MISSION and not self.mission.mission:
            return CommandResult.DENIED
        if mode is FlightMode.MISSION and self.mission_finished:
            self.set_current(0)
        if mode is FlightMode.TAKEOFF:
            self.takeoff_alt_m = float(self.params["MIS_TAKEOFF_ALT"])
        self.enter_mode(mode)
        return CommandResult.ACCEPTED

    def enter_mode(self, mode: FlightMode) -> None:
        changed = mode is not self.mode
        self.mode = mode
        f, s = self.fleet, self.slot
        f.collecting[s] = False
        pos = f.pos_m[s]
        if not self.armed:
            return
        if mode in (FlightMode.HOLD, FlightMode.GUIDED):
            f.target_m[s] = pos
            if self.landed_state is not LandedState.ON_GROUND:
                self.landed_state = LandedState.IN_AIR
        elif mode is FlightMode.TAKEOFF:
            f.target_m[s] = (pos[0], pos[1], max(pos[2], self.takeoff_alt_m))
            if self.landed_state is LandedState.ON_GROUND:
                self.landed_state = LandedState.TAKEOFF
        elif mode is FlightMode.LAND:
            f.target_m[s] = (pos[0], pos[1], 0.0)
            if self.landed_state is not LandedState.ON_GROUND:
                self.landed_state = LandedState.LANDING
        elif mode is FlightMode.RTL:
            if self.landed_state is LandedState.ON_GROUND:
                self.touchdown()  # RTL on the ground: already home, disarm (and leave if low)
                return
            self._start_rtl()
        elif mode is FlightMode.MISSION:
            self._nav = NavState.IDLE
            self._item = None
            self._begin_item(self.current_seq)
        if changed:
            log.debug("vehicle %d: mode %s", self.sysid, mode.name)

    def _start_rtl(self) -> None:
        f, s = self.fleet, self.slot
        pos = f.pos_m[s]
        self._rtl_stage = RtlStage.CLIMB
        f.target_m[s] = (pos[0], pos[1], max(pos[2], self.params["RTL_RETURN_ALT"]))
        f.h_speed_m_s[s] = self.params["MPC_XY_CRUISE"]

    def update(self, *, dist_h_m: float, dz_m: float, sim_s: float) -> None:
        """Discrete logic after one kinematic step. ``dist_h_m``/``dz_m``: distance left to the
        target (horizontal; vertical, target minus position)."""
        self.sim_s = sim_s
        f, s = self.fleet, self.slot
        if self.phase is VehiclePhase.RECHARGING:
            until = self.recharge_until_s
            if until is not None and sim_s >= until:
                self._rejoin(sim_s)
            elif until is not None and self.cfg.recharge_s:
                # on the link while charging: the battery fills linearly
                f.used_j[s] = self._used_at_leave_j * max(0.0, until - sim_s) / self.cfg.recharge_s
            return
        if self.phase is not VehiclePhase.ACTIVE:
            return
        if not self.armed:
            if (
                self.landed_state is LandedState.ON_GROUND
                and self.battery_fraction < self.cfg.low_battery_fraction
                and not self.low_battery_rtl
            ):
                # a low battery on the ground needs no flight home: leave to recharge at once
                self.low_battery_rtl = True
                self.statustext("Low battery on the ground: recharging", M.MAV_SEVERITY_CRITICAL)
                self._leave()
            return
        z = f.pos_m[s, 2]
        ls = self.landed_state
        if ls is LandedState.TAKEOFF:
            f.h_speed_m_s[s] = 0.0 if z < min(2.0, f.target_m[s, 2] - 0.5) else self.cruise_m_s
            if z >= 0.5:
                f.airborne[s] = True
            if z >= 2.0 or abs(dz_m) < ALT_ACCEPT_M:
                self.landed_state = LandedState.IN_AIR
        elif ls is not LandedState.ON_GROUND:
            f.airborne[s] = True
        self._battery_failsafe()
        mode = self.mode
        if mode is FlightMode.TAKEOFF:
            if abs(dz_m) < 0.3 and dist_h_m < 0.5:
                self.landed_state = LandedState.IN_AIR
                self.enter_mode(FlightMode.HOLD)
        elif mode is FlightMode.LAND:
            if z <= TOUCHDOWN_M:
                self.touchdown()
        elif mode is FlightMode.RTL:
            self._rtl_step(dist_h_m, dz_m, z)
        elif mode is FlightMode.MISSION and self._nav is NavState.RETURN:
            self._rtl_step(dist_h_m, dz_m, z)
        elif mode is FlightMode.MISSION:
            self._mission_step(dist_h_m, dz_m, z, sim_s)

    def _rtl_step(self, dist_h_m: float, dz_m: float, z: float) -> None:
        f, s = self.fleet, self.slot
        if self._rtl_stage is RtlStage.CLIMB and abs(dz_m) < ALT_ACCEPT_M:
            self._rtl_stage = RtlStage.RETURN
            f.target_m[s] = (self.home_m[0], self.home_m[1], z)
        elif self._rtl_stage is RtlStage.RETURN and dist_h_m < 0.5 and abs(dz_m) < ALT_ACCEPT_M:
            self._rtl_stage = RtlStage.DESCEND
            self.landed_state = LandedState.LANDING
            f.target_m[s] = self.home_m
        elif self._rtl_stage is RtlStage.DESCEND and z <= TOUCHDOWN_M:
            self.touchdown()

    def touchdown(self) -> None:
        f, s = self.fleet, self.slot
        f.pos_m[s, 2] = 0.0
        f.target_m[s] = f.pos_m[s]
        f.airborne[s] = False
        f.collecting[s] = False
        f.moving[s] = False
        f.h_speed_m_s[s] = self.cruise_m_s
        self.landed_state = LandedState.ON_GROUND
        self.armed = False
        self._nav = NavState.IDLE
        if (
            self.mode is FlightMode.RTL
            and self.mission_finished
            and self.fw.mission_mode_after_rtl_landing
        ):
            # PX4, home from its mission's own RTL item: AUTO.MISSION again once disarmed
            self.mode = FlightMode.MISSION
        self.statustext("Landing detected; disarmed")
        if self.low_battery_rtl:
            self._leave()

    def _battery_failsafe(self) -> None:
        frac = self.battery_fraction
        if frac <= 0.0 and self.mode is not FlightMode.LAND:
            self.low_battery_rtl = True
            self.statustext("Battery depleted: landing", M.MAV_SEVERITY_EMERGENCY)
            self.enter_mode(FlightMode.LAND)
        elif frac < self.cfg.low_battery_fraction and not self.low_battery_rtl:
            self.low_battery_rtl = True
            self.statustext("Low battery: returning to launch", M.MAV_SEVERITY_CRITICAL)
            if self.mode not in (FlightMode.LAND, FlightMode.RTL):
                self.enter_mode(FlightMode.RTL)

    def _leave(self) -> None:
        if self.cfg.recharge_s is None:
            self.phase = VehiclePhase.LEFT
            log.info("vehicle %d left the swarm (low battery, no recharge)", self.sysid)
        else:
            self.phase = VehiclePhase.RECHARGING
            self._used_at_leave_j = float(self.fleet.used_j[self.slot])
            self.recharge_until_s = self.sim_s + self.cfg.recharge_s
            log.info(
                "vehicle %d left the swarm to recharge for %.0f s", self.sysid, self.cfg.recharge_s
            )

    def _rejoin(self, sim_s: float) -> None:
        log.info("vehicle %d recharged; rejoining", self.sysid)
        self.fleet.used_j[self.slot] = 0.0
        self.phase = VehiclePhase.ACTIVE
        self._boot(wall_s=self.now_wall_s, sim_s=sim_s)
        self.statustext("Battery replaced; ready")
