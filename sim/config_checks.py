"""The scenario's cross-field rules: what :class:`sim.config.Scenario` checks once every field
is valid on its own (cells inside the grid and the area's polygon, UAV counts, devices, the
swarm schedule). Kept apart from the field definitions so that each file has one job; the
scenario's validator calls :func:`cross_problems`."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

from sim.geo import GriddedArea, cells_in_area, polygon_problems

if TYPE_CHECKING:
    from sim.config_sections import (
        DeviceConfig,
        MissionConfig,
        StrategicCell,
        SwarmDynamics,
        UavConfig,
    )

__all__ = ["AllTrue", "CheckedScenario", "area_problems", "cross_problems"]


class CheckedScenario(GriddedArea, Protocol):
    """What the rules read of a scenario (:class:`sim.config.Scenario` is one): its sections
    and the geometry's view of it. A protocol, so that this module never imports the scenario
    whose validator calls it."""

    @property
    def strategic(self) -> list[StrategicCell]: ...

    @property
    def devices(self) -> DeviceConfig: ...

    @property
    def uav(self) -> UavConfig: ...

    @property
    def mission(self) -> MissionConfig: ...

    @property
    def swarm(self) -> SwarmDynamics: ...


def cross_problems(s: CheckedScenario) -> list[str]:
    """Every rule between fields (grid, strategic and start cells, devices, schedule, area); one
    line per problem naming the field, empty when the scenario is consistent."""
    rows, cols = s.grid.rows, s.grid.cols
    out: list[str] = []
    seen: set[tuple[int, int]] = set()
    for k, sc in enumerate(s.strategic):
        r, c = sc.cell
        if not (0 <= r < rows and 0 <= c < cols):
            out.append(
                f"strategic.{k}.cell: [{r}, {c}] is outside the grid; rows must be 0..{rows - 1}, cols 0..{cols - 1}"
            )
        if (r, c) in seen:
            out.append(
                f"strategic.{k}.cell: [{r}, {c}] is listed twice; give each strategic cell once"
            )
        seen.add((r, c))
    out.extend(area_problems(s))
    if s.uav.count > s.uav.max_count:
        out.append(
            f"uav.count: {s.uav.count} exceeds uav.max_count {s.uav.max_count}; raise uav.max_count"
        )
    if s.uav.max_count > rows * cols:
        out.append(
            f"uav.max_count: {s.uav.max_count} UAVs cannot fit on {rows * cols} cells; allowed 1..{rows * cols}"
        )
    if s.uav.start_cells is not None:
        starts = [tuple(c) for c in s.uav.start_cells]
        for k, (r, c) in enumerate(starts):
            if not (0 <= r < rows and 0 <= c < cols):
                out.append(
                    f"uav.start_cells.{k}: [{r}, {c}] is outside the grid; rows 0..{rows - 1}, cols 0..{cols - 1}"
                )
        if len(set(starts)) != len(starts):
            out.append("uav.start_cells: two UAVs share a start cell; give each UAV its own cell")
        if len(starts) > s.uav.max_count:
            out.append(
                f"uav.start_cells: {len(starts)} cells for at most uav.max_count={s.uav.max_count} UAVs"
            )
    if s.devices.positions_m is not None:
        for k, (x, y) in enumerate(s.devices.positions_m):
            if not (0 <= x <= s.area.width_m and 0 <= y <= s.area.height_m):
                out.append(
                    f"devices.positions_m.{k}: [{x}, {y}] is outside the area; x 0..{s.area.width_m}, y 0..{s.area.height_m}"
                )
    for k, ev in enumerate(s.swarm.schedule):
        if ev.slot >= s.mission.slots:
            out.append(
                f"swarm.schedule.{k}.slot: {ev.slot} is past the frame; allowed 0..{s.mission.slots - 1}"
            )
        if ev.join == 0 and ev.leave == 0:
            out.append(f"swarm.schedule.{k}: an event needs join or leave > 0")
    return out


class AllTrue:
    """Stands for an all-True mask without building one (scenarios without a polygon)."""

    def __getitem__(self, _: object) -> bool:
        return True


def area_problems(s: CheckedScenario) -> list[str]:
    """Origin and polygon; with a polygon, strategic and start cells must lie in it."""
    a = s.area
    out: list[str] = []
    if a.polygon is None:
        return out
    if a.origin is None:
        out.append(
            "area.polygon: needs area.origin {lat, lon}, the grid's south-west corner that the polygon "
            "is placed against"
        )
        return out
    problems = polygon_problems(s)
    if problems:
        return out + problems
    inside = cells_in_area(s)
    rows, cols = s.grid.rows, s.grid.cols
    for k, sc in enumerate(s.strategic):
        r, c = sc.cell
        if 0 <= r < rows and 0 <= c < cols and not inside[r * cols + c]:
            out.append(
                f"strategic.{k}.cell: [{r}, {c}] lies outside area.polygon (no-fly); pick a cell inside it"
            )
    for k, cell in enumerate(s.uav.start_cells or []):
        r, c = cell
        if 0 <= r < rows and 0 <= c < cols and not inside[r * cols + c]:
            out.append(
                f"uav.start_cells.{k}: [{r}, {c}] lies outside area.polygon (no-fly); launch from a cell inside it"
            )
    n_in = int(inside.sum())
    if s.uav.max_count > n_in:
        out.append(
            f"uav.max_count: {s.uav.max_count} UAVs cannot fit on the {n_in} cells inside area.polygon; "
            f"allowed 1..{n_in}"
        )
    return out
