"""The plan as it crosses packages: each UAV's route and the strategic cells it was made for.

``planner`` builds these (:class:`planner.base.Plan` holds them); ``mavlink_bridge`` turns the
routes into missions and ``api`` stores their JSON form. They live in ``sim`` because both the
planner and the bridge read them and the bridge may not import the planner. Cells are grid
``(row, col)`` indices.

The JSON form (``to_json`` / ``from_json``) is the one ``swarmplan plan --json`` prints:
``{"id": 0, "cells": [[4, 0], [3, 0], ...]}`` and ``{"cell": [1, 3], "demand": 3}``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from sim.errors import SwarmplanError

__all__ = ["GridCell", "UavRoute", "StrategicDemand", "RoutePlan", "PlanFormatError"]

#: ``(row, col)`` of a grid cell
GridCell = tuple[int, int]


class PlanFormatError(SwarmplanError, ValueError):
    """A JSON route or strategic entry without a needed field or with a bad value; the message
    names the field (``uavs.2.cells``) and what is expected."""


@dataclass(frozen=True)
class UavRoute:
    """One UAV's cell sequence over the rest of the frame.

    :param id: the UAV's slot id in the plan (the service maps slots to MAVLink system ids).
    :param cells: ``cells[0]`` is the cell the route starts from, each later entry one time slot.
    """

    id: int
    cells: tuple[GridCell, ...]

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "cells": [[r, c] for r, c in self.cells]}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], *, where: str = "uav") -> UavRoute:
        """Parse ``{"id": int, "cells": [[row, col], ...]}``; ``where`` prefixes error messages."""
        if not isinstance(obj, Mapping) or "id" not in obj or "cells" not in obj:
            raise PlanFormatError(f"{where}: needs 'id' and 'cells'")
        try:
            uid = int(obj["id"])
        except (TypeError, ValueError):
            raise PlanFormatError(f"{where}.id: {obj['id']!r} is not an integer") from None
        raw = obj["cells"]
        if not isinstance(raw, Sequence) or isinstance(raw, str):
            raise PlanFormatError(f"{where}.cells: expected a list of [row, col]")
        return cls(id=uid, cells=tuple(_cell(c, f"{where}.cells.{j}") for j, c in enumerate(raw)))


@dataclass(frozen=True)
class StrategicDemand:
    """A strategic cell and the visits it needs per time frame, as the plan was made for.

    (Not :class:`sim.config.StrategicCell`, the scenario's validated input; this is its copy
    in the plan.)
    """

    cell: GridCell
    demand: int

    def to_json(self) -> dict[str, Any]:
        return {"cell": [self.cell[0], self.cell[1]], "demand": self.demand}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any], *, where: str = "strategic") -> StrategicDemand:
        """Parse ``{"cell": [row, col], "demand": int}``."""
        if not isinstance(obj, Mapping) or "cell" not in obj or "demand" not in obj:
            raise PlanFormatError(f"{where}: needs 'cell' and 'demand'")
        try:
            demand = int(obj["demand"])
        except (TypeError, ValueError):
            raise PlanFormatError(f"{where}.demand: {obj['demand']!r} is not an integer") from None
        return cls(cell=_cell(obj["cell"], f"{where}.cell"), demand=demand)


@runtime_checkable
class RoutePlan(Protocol):
    """What a consumer of a plan's routes needs (``planner.base.Plan`` is one): the grid it was
    made for, ``(rows, cols)``, and one route per UAV."""

    @property
    def grid(self) -> tuple[int, int]: ...

    @property
    def uavs(self) -> Sequence[UavRoute]: ...


def _cell(c: Any, where: str) -> GridCell:
    try:
        if isinstance(c, str) or len(c) != 2:
            raise TypeError
        return (int(c[0]), int(c[1]))
    except (TypeError, ValueError):
        raise PlanFormatError(f"{where}: {c!r} is not [row, col] integers") from None
