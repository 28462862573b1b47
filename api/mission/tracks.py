"""One UAV of a flown mission, as the closed loop tracks it: its state in the mission
(:class:`UavState`) and its track (:class:`UavTrack`): cells flown, its route of the current
plan and where it stands in it, the time and energy it has used."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

__all__ = ["UavState", "UavTrack"]


class UavState(StrEnum):
    """Where one UAV stands in its mission (stored as its value)."""

    WAITING = "waiting"  #: in the swarm, not flying its mission yet (a joiner, a re-flight)
    FLYING = "flying"  #: flying its mission
    FINISHED = "finished"  #: its part is done (on the ground, or on its way home)
    LEFT = "left"  #: out of the swarm (lost, low battery, the operator's, upload failed)


@dataclass
class UavTrack:
    sysid: int
    slot: int
    state: UavState = UavState.WAITING
    cell: int = -1  # flat index of the last cell (visited, or planned from)
    track: list[int] = field(default_factory=list)
    plan_cells: list[int] = field(default_factory=list)
    plan_index: int = 0
    #: the mission's plan version its plan_cells come from (a vehicle left out of a replan --
    #: gone, or done -- keeps its last plan, which no longer says what slot the swarm is in)
    plan_version: int = 0
    time_used_s: float = 0.0
    energy_j: float = 0.0
    energy_strategic_j: float = 0.0
    energy_non_strategic_j: float = 0.0
    last_xy: tuple[float, float] | None = None
    airborne_seen: bool = False
    #: times the service flew it again from the ground with its plan unfinished (a restart
    #: found it landed, or it stayed on the ground after being told to fly)
    reflown: int = 0
    #: when (monotonic s) it was last seen on the ground and disarmed while 'flying' (not stored)
    grounded_since_s: float | None = None
    #: how many of its view's ``reached_cells`` were taken in (None: none seen yet; not stored)
    reached_seen: int | None = None
    #: visits counted from positions that no MISSION_ITEM_REACHED confirmed yet, and the other
    #: way round (flat cells, the last :data:`api.mission.visits._UNMATCHED_MAX`; not stored)
    pos_unmatched: list[int] = field(default_factory=list)
    reached_unmatched: list[int] = field(default_factory=list)

    def plan_done(self) -> bool:
        """Whether no cell of its plan is left to fly to: past its plan index, the plan only
        hovers where it is (a plan ending in a hover repeats its last cell, and a visit sets
        the index to the first of the repeats)."""
        return all(c == self.cell for c in self.plan_cells[self.plan_index + 1 :])
