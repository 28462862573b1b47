"""Plans -> MAVLink mission items, in the conventions of PX4 and ArduPilot, and their validation.

A plan (the JSON of ``swarmplan plan --json``) gives every UAV a cell sequence whose first entry
is its start cell and each later entry one time slot. :func:`build_mission` turns one UAV's
sequence into the items a flight controller flies:

=====  ===========================  =====================================================
seq    item                         values
=====  ===========================  =====================================================
(0)    home (ArduPilot only)        NAV_WAYPOINT, frame GLOBAL (0), start cell, AMSL alt
0      NAV_TAKEOFF (22)             start cell centre, p7 = ``uav.altitude_m`` (relative)
1..    NAV_WAYPOINT (16)            each newly entered cell's centre; p1 hold = D_data of the
                                    cell (eq. 8, :attr:`sim.model.SystemModel.cell_data_s`)
                                    plus ``uav.hover_s`` per hover slot that follows; p2
                                    acceptance radius; p4 yaw NaN (PX4) / 0 (ArduPilot)
last   NAV_RETURN_TO_LAUNCH (20)    frame MISSION (2), no params; or NAV_LAND (21) at the
                                    last cell (``end=MissionEnd.LAND``)
=====  ===========================  =====================================================

Positions use ``MAV_FRAME_GLOBAL_RELATIVE_ALT_INT`` (6): ``x``/``y`` are int32 degrees * 1e7 as
``MISSION_ITEM_INT`` carries them, so an uploaded mission downloads bit-equal. Float params are
rounded to float32 here, for the same reason. Where this departs from the model: the model
collects data on every *move* into a cell and none on a hover (eq. 12); the mission merges a
run of hovers into the hold of the cell hovered over. ArduPilot stores the hold time as whole
seconds, so for ArduPilot it is rounded *up* (a shorter hold would cut the data collection).

:func:`validate_mission` checks everything before anything is sent: seq from 0 without gaps,
exactly one current item, known frames that fit the command, coordinates in range, finite
altitudes, DO_JUMP targets inside the mission, and the firmware's convention for seq 0.

The QGroundControl ``.plan`` and Mission Planner ``.waypoints`` readers and writers live in
:mod:`mavlink_bridge.formats` (which imports this module, never the other way round).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from enum import StrEnum
from typing import Any

import numpy as np

from mavlink_bridge.errors import MissionValidationError, PlanJsonError
from mavlink_bridge.geodesy import cell_center_wgs84, deg_to_e7, wgs84_to_cell
from sim.config import Scenario
from sim.geo import GeoOrigin
from sim.mavlink_enums import (
    ABSOLUTE_FRAMES,
    GLOBAL_FRAMES,
    POSITION_COMMANDS,
    RELATIVE_FRAMES,
    Firmware,
    MavCmd,
    MavFrame,
    MissionType,
)
from sim.mission_item import MissionItem, f32, missions_equal
from sim.plan_types import PlanFormatError, RoutePlan, UavRoute

log = logging.getLogger(__name__)

__all__ = [
    "MavCmd",
    "MavFrame",
    "MissionType",
    "Firmware",
    "MissionEnd",
    "MissionItem",
    "build_mission",
    "build_missions",
    "plan_uav_cells",
    "validate_mission",
    "mission_problems",
    "missions_equal",
    "waypoint_cells",
    "first_flight_seq",
    "sysid_for_uav",
    "uav_for_sysid",
]


class MissionEnd(StrEnum):
    """What a mission does after its last waypoint."""

    RTL = "rtl"
    LAND = "land"


def sysid_for_uav(uav_id: int) -> int:
    """Default sysid of plan UAV ``uav_id``: vehicles count from 1, plan ids from 0."""
    return int(uav_id) + 1


def uav_for_sysid(sysid: int) -> int:
    return int(sysid) - 1


def first_flight_seq(firmware: Firmware | str) -> int:
    """Seq of the first item flown: 0 on PX4, 1 on ArduPilot (seq 0 is home)."""
    return 1 if Firmware.parse(firmware) is Firmware.ARDUPILOT else 0


# ---- plans -----------------------------------------------------------------------------------


def _plan_dict(plan: Mapping[str, Any] | Any) -> Mapping[str, Any]:
    if hasattr(plan, "to_json") and not isinstance(plan, Mapping):
        plan = plan.to_json()
    if not isinstance(plan, Mapping):
        raise PlanJsonError(
            f"plan: expected the JSON object of `swarmplan plan --json`, got {type(plan).__name__}"
        )
    return plan


def plan_uav_cells(
    plan: RoutePlan | Mapping[str, Any], *, scenario: Scenario
) -> dict[int, list[tuple[int, int]]]:
    """UAV id -> cell sequence of a plan (a typed :class:`sim.plan_types.RoutePlan` such as
    ``planner.base.Plan``, or the JSON object of ``swarmplan plan --json``), checked against
    the scenario's grid."""
    if isinstance(plan, RoutePlan):
        typed = plan
        return _checked_routes(typed.grid, lambda: tuple(typed.uavs), scenario)
    p = _plan_dict(plan)
    return _checked_routes(p.get("grid"), lambda: _routes_of_json(p), scenario)


def _checked_routes(
    grid: Any, routes_of: Callable[[], tuple[UavRoute, ...]], scenario: Scenario
) -> dict[int, list[tuple[int, int]]]:
    rows, cols = scenario.grid.rows, scenario.grid.cols
    if grid is not None:
        if not (isinstance(grid, Sequence) and len(grid) == 2):
            raise PlanJsonError(f"plan.grid: {grid!r} is not [rows, cols]")
        if (int(grid[0]), int(grid[1])) != (rows, cols):
            raise PlanJsonError(
                f"plan.grid: the plan is for a {grid[0]}x{grid[1]} grid but the scenario has {rows}x{cols};"
                " pass the scenario the plan was made with (--scenario FILE)"
            )
    routes = routes_of()
    if not routes:
        raise PlanJsonError(
            "plan.uavs: missing or empty; give the output of `swarmplan plan --json`"
        )
    out: dict[int, list[tuple[int, int]]] = {}
    for k, u in enumerate(routes):
        if not u.cells:
            raise PlanJsonError(f"plan.uavs.{k}.cells: empty; cells[0] must be the start cell")
        for j, (r, c) in enumerate(u.cells):
            if not (0 <= r < rows and 0 <= c < cols):
                raise PlanJsonError(
                    f"plan.uavs.{k}.cells.{j}: [{r}, {c}] is outside the {rows}x{cols} grid;"
                    " pass the scenario the plan was made with (--scenario FILE)"
                )
        if u.id in out:
            raise PlanJsonError(f"plan.uavs.{k}.id: UAV {u.id} is listed twice")
        out[u.id] = list(u.cells)
    return out


def _routes_of_json(p: Mapping[str, Any]) -> tuple[UavRoute, ...]:
    uavs = p.get("uavs")
    if not isinstance(uavs, Sequence) or isinstance(uavs, str):
        return ()
    try:
        return tuple(UavRoute.from_json(u, where=f"plan.uavs.{k}") for k, u in enumerate(uavs))
    except PlanFormatError as err:
        raise PlanJsonError(str(err)) from None


def _cell_latlon_e7(
    cells: Sequence[tuple[int, int]], *, origin: GeoOrigin, scenario: Scenario
) -> np.ndarray:
    arr = np.asarray(cells, dtype=float).reshape(-1, 2)
    lat, lon = cell_center_wgs84(arr[:, 0], arr[:, 1], origin=origin, scenario=scenario)
    return np.stack([deg_to_e7(lat), deg_to_e7(lon)], axis=1)


def build_mission(
    plan: Mapping[str, Any] | Any,
    uav_id: int,
    *,
    origin: GeoOrigin,
    scenario: Scenario,
    firmware: Firmware | str = Firmware.PX4,
    end: MissionEnd | str = MissionEnd.RTL,
    acceptance_radius_m: float | None = None,
    altitude_m: float | None = None,
    cell_data_s: Sequence[float] | np.ndarray | None = None,
) -> list[MissionItem]:
    """The mission of UAV ``uav_id`` of ``plan`` (see the module docstring for its items).

    :param plan: the JSON dict of ``swarmplan plan --json`` (or an object with ``to_json()``).
    :param origin: WGS84 of the area's SW corner (:class:`~sim.geo.GeoOrigin`, or the bridge's subclass).
    :param scenario: the scenario the plan was made for (grid, area, altitude, hover time).
    :param firmware: ``px4`` (items from seq 0) or ``ardupilot`` (seq 0 is home).
    :param end: ``rtl`` or ``land`` after the last waypoint.
    :param acceptance_radius_m: waypoint p2; default the scenario's ``uav.kinematics.acceptance_radius_m``
        with the copter timing, else a tenth of the smaller cell side, at most 5 m.
    :param altitude_m: flight altitude relative to home; default ``scenario.uav.altitude_m``.
    :param cell_data_s: D_data per cell index, shape ``(n_cells,)``; default from
        :class:`sim.model.SystemModel` (pass it when building many missions).
    :returns: validated items, seq 0..n-1, seq 0 current.
    """
    fw = Firmware.parse(firmware)
    end = MissionEnd(end)
    tracks = plan_uav_cells(plan, scenario=scenario)
    if int(uav_id) not in tracks:
        raise PlanJsonError(f"uav {uav_id}: not in the plan; its UAVs are {sorted(tracks)}")
    cells = tracks[int(uav_id)]
    if cell_data_s is None:
        from sim.model import SystemModel

        cell_data_s = SystemModel.from_scenario(scenario).cell_data_s
    d_data = np.asarray(cell_data_s, dtype=float)
    alt = scenario.uav.altitude_m if altitude_m is None else float(altitude_m)
    if not 0.0 < alt <= 10_000.0:
        raise PlanJsonError(f"altitude_m: {alt} m must be in (0, 10000]")
    if altitude_m is not None and abs(alt - scenario.uav.altitude_m) > 1e-9:
        # the hold times (eq. 8) assume the scenario's altitude; eq. (7) bounds it from above
        from sim.model import link_budget

        h_max = float(
            link_budget(horizontal_m=0.0, altitude_m=alt, scenario=scenario)["max_altitude_m"]
        )
        if alt > h_max:
            raise PlanJsonError(
                f"altitude_m: {alt} m is above the model's maximum {h_max:.1f} m (eq. 7);"
                " fly lower or change the scenario"
            )
        log.warning(
            "altitude %.1f m differs from the scenario's %.1f m: hold times assume the scenario's",
            alt,
            scenario.uav.altitude_m,
        )
    if d_data.shape != (scenario.n_cells,):
        raise PlanJsonError(f"cell_data_s: shape {d_data.shape}, expected ({scenario.n_cells},)")
    ch, cw = scenario.cell_size_m
    if acceptance_radius_m is not None:
        accept = float(acceptance_radius_m)
    elif scenario.uav.kinematics.model == "copter":
        accept = scenario.uav.kinematics.acceptance_radius_m  # the radius its timing assumes
    else:
        accept = min(5.0, 0.1 * min(ch, cw))
    hover_s = scenario.uav.hover_s
    cols = scenario.grid.cols
    yaw = math.nan if fw is Firmware.PX4 else 0.0

    # runs of equal cells: (cell, hold_s); the start run collects no data (the model counts
    # D_data on a move into a cell), later runs collect D_data once plus hover_s per hover
    runs: list[list[Any]] = [[cells[0], (0.0)]]
    for k in range(1, len(cells)):
        if cells[k] == cells[k - 1]:
            runs[-1][1] += hover_s
        else:
            r, c = cells[k]
            runs.append([cells[k], float(d_data[r * cols + c])])
    pos = _cell_latlon_e7([run[0] for run in runs], origin=origin, scenario=scenario)

    items: list[MissionItem] = []

    def add(**kw: Any) -> None:
        items.append(MissionItem(seq=len(items), current=1 if not items else 0, **kw))

    if fw is Firmware.ARDUPILOT:
        add(
            command=MavCmd.NAV_WAYPOINT,
            frame=MavFrame.GLOBAL,
            x=int(pos[0, 0]),
            y=int(pos[0, 1]),
            z=f32(origin.alt_amsl_m),
        )
    add(
        command=MavCmd.NAV_TAKEOFF,
        frame=MavFrame.GLOBAL_RELATIVE_ALT_INT,
        param4=yaw,
        x=int(pos[0, 0]),
        y=int(pos[0, 1]),
        z=f32(alt),
    )
    for k, (_, hold) in enumerate(runs):
        if k == 0 and hold <= 0.0:
            continue  # nothing to do over the start cell: the takeoff is there
        if fw is Firmware.ARDUPILOT:
            hold = float(math.ceil(hold - 1e-9))
        add(
            command=MavCmd.NAV_WAYPOINT,
            frame=MavFrame.GLOBAL_RELATIVE_ALT_INT,
            param1=f32(hold),
            param2=f32(accept),
            param3=0.0,
            param4=yaw,
            x=int(pos[k, 0]),
            y=int(pos[k, 1]),
            z=f32(alt),
        )
    if end is MissionEnd.RTL:
        add(command=MavCmd.NAV_RETURN_TO_LAUNCH, frame=MavFrame.MISSION)
    else:
        add(
            command=MavCmd.NAV_LAND,
            frame=MavFrame.GLOBAL_RELATIVE_ALT_INT,
            param4=yaw,
            x=int(pos[-1, 0]),
            y=int(pos[-1, 1]),
            z=0.0,
        )
    items = [replace(it, command=int(it.command), frame=int(it.frame)) for it in items]
    validate_mission(items, firmware=fw)
    return items


def build_missions(
    plan: Mapping[str, Any] | Any,
    *,
    origin: GeoOrigin,
    scenario: Scenario,
    firmware: Firmware | str = Firmware.PX4,
    end: MissionEnd | str = MissionEnd.RTL,
    acceptance_radius_m: float | None = None,
) -> dict[int, list[MissionItem]]:
    """:func:`build_mission` for every UAV of the plan: UAV id -> items."""
    from sim.model import SystemModel

    d_data = SystemModel.from_scenario(scenario).cell_data_s
    return {
        uid: build_mission(
            plan,
            uid,
            origin=origin,
            scenario=scenario,
            firmware=firmware,
            end=end,
            acceptance_radius_m=acceptance_radius_m,
            cell_data_s=d_data,
        )
        for uid in plan_uav_cells(plan, scenario=scenario)
    }


# ---- validation ------------------------------------------------------------------------------


def mission_problems(
    items: Sequence[MissionItem],
    *,
    firmware: Firmware | str | None = None,
    require_current: bool = True,
) -> list[str]:
    """Every problem of a mission, one line each naming the item and field (empty: valid)."""
    out: list[str] = []
    n = len(items)
    if n == 0:
        return ["mission: no items; a mission needs at least one"]
    if n > 65535:
        out.append(f"mission: {n} items; MISSION_COUNT allows at most 65535")
    currents = [it.seq for it in items if it.current == 1]
    if require_current and len(currents) != 1:
        out.append(
            f"mission: {len(currents)} items marked current ({currents}); exactly one must be"
        )
    elif len(currents) > 1:
        out.append(
            f"mission: {len(currents)} items marked current ({currents}); at most one may be"
        )
    mtypes = {it.mission_type for it in items}
    if len(mtypes) > 1:
        out.append(f"mission: mixed mission_type {sorted(mtypes)}; upload one type at a time")
    for k, it in enumerate(items):
        w = f"item {k}"
        if it.seq != k:
            out.append(f"{w}: seq {it.seq}, expected {k} (seq must count from 0 without gaps)")
        if it.mission_type not in (MissionType.MISSION, MissionType.FENCE, MissionType.RALLY):
            out.append(
                f"{w}: mission_type {it.mission_type} is not 0 (mission), 1 (fence) or 2 (rally)"
            )
        if it.current not in (0, 1):
            out.append(f"{w}: current {it.current} must be 0 or 1")
        if it.autocontinue not in (0, 1):
            out.append(f"{w}: autocontinue {it.autocontinue} must be 0 or 1")
        if not 0 <= it.command <= 65535:
            out.append(f"{w}: command {it.command} is not a uint16 MAV_CMD")
        if it.frame not in MavFrame._value2member_map_:
            out.append(f"{w}: frame {it.frame} is not a MAV_FRAME")
        if it.command in POSITION_COMMANDS and it.frame not in GLOBAL_FRAMES:
            out.append(
                f"{w}: command {it.command} carries a position but frame {it.frame} is not global; use frame 6"
            )
        if it.frame in GLOBAL_FRAMES and it.command in POSITION_COMMANDS:
            if not -900_000_000 <= it.x <= 900_000_000:
                out.append(f"{w}: latitude {it.x / 1e7} is outside -90..90")
            if not -1_800_000_000 <= it.y <= 1_800_000_000:
                out.append(f"{w}: longitude {it.y / 1e7} is outside -180..180")
        if not math.isfinite(it.z):
            out.append(f"{w}: altitude z is {it.z}; give a finite value in metres")
        elif (
            it.command in (MavCmd.NAV_WAYPOINT, MavCmd.NAV_TAKEOFF)
            and it.frame in RELATIVE_FRAMES
            and not 0 < it.z <= 10_000
        ):
            out.append(f"{w}: relative altitude {it.z} m must be in (0, 10000]")
        if it.command == MavCmd.NAV_WAYPOINT and it.frame not in ABSOLUTE_FRAMES:
            if not (math.isnan(it.param1) or it.param1 >= 0):
                out.append(f"{w}: hold time param1 {it.param1} s is negative")
            if not (math.isnan(it.param2) or it.param2 >= 0):
                out.append(f"{w}: acceptance radius param2 {it.param2} m is negative")
        if it.command == MavCmd.DO_JUMP and not 0 <= it.param1 < n:
            out.append(f"{w}: DO_JUMP target {it.param1} is outside 0..{n - 1}")
    if firmware is not None and not out:
        fw = Firmware.parse(firmware)
        first = items[0]
        if fw is Firmware.ARDUPILOT:
            if first.command != MavCmd.NAV_WAYPOINT or first.frame not in ABSOLUTE_FRAMES:
                out.append(
                    "item 0: ArduPilot reads seq 0 as home; it must be NAV_WAYPOINT (16) in frame 0"
                )
        elif (
            first.command == MavCmd.NAV_WAYPOINT
            and first.frame in ABSOLUTE_FRAMES
            and n > 1
            and items[1].command == MavCmd.NAV_TAKEOFF
        ):
            out.append(
                "item 0: looks like an ArduPilot home item, but PX4 flies seq 0; drop it or use firmware ardupilot"
            )
    return out


def validate_mission(
    items: Sequence[MissionItem],
    *,
    firmware: Firmware | str | None = None,
    require_current: bool = True,
    sysid: int | None = None,
) -> None:
    """Raise :class:`MissionValidationError` listing every problem (see :func:`mission_problems`)."""
    problems = mission_problems(items, firmware=firmware, require_current=require_current)
    if problems:
        raise MissionValidationError(problems, sysid=sysid)


def waypoint_cells(
    items: Sequence[MissionItem], *, origin: GeoOrigin, scenario: Scenario
) -> dict[int, tuple[int, int]]:
    """seq -> (row, col) of every NAV_WAYPOINT inside the area (ArduPilot's home excluded):
    reaching such an item means its cell's data was collected."""
    seqs, lats, lons = [], [], []
    for it in items:
        if it.command == MavCmd.NAV_WAYPOINT and it.frame in GLOBAL_FRAMES - ABSOLUTE_FRAMES:
            seqs.append(it.seq)
            lats.append(it.x / 1e7)
            lons.append(it.y / 1e7)
    if not seqs:
        return {}
    r, c = wgs84_to_cell(np.array(lats), np.array(lons), origin=origin, scenario=scenario)
    return {s: (int(a), int(b)) for s, a, b in zip(seqs, r, c, strict=True) if a >= 0}
