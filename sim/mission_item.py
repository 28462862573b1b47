"""One mission item, the same on both sides of the link (the emulator stores what the bridge sends).

:class:`MissionItem` is one ``MISSION_ITEM_INT`` in canonical form; :func:`missions_equal`
compares missions the way a round trip over the wire must preserve them (float32 params, NaN
equal to NaN).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sim.mavlink_enums import GLOBAL_FRAMES, POSITION_COMMANDS, MissionType

__all__ = ["MissionItem", "missions_equal", "f32"]


def f32(v: float) -> float:
    """Round to float32 as the wire carries params (NaN stays NaN)."""
    return float(np.float32(v))


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One ``MISSION_ITEM_INT``: ``x``/``y`` are degrees * 1e7 in global frames (else raw
    params 5/6), ``z`` metres (relative to home in frame 6). Float params are float32 values."""

    seq: int
    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    current: int = 0
    autocontinue: int = 1
    mission_type: int = MissionType.MISSION

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7

    @property
    def has_position(self) -> bool:
        return self.frame in GLOBAL_FRAMES and self.command in POSITION_COMMANDS

    @property
    def params(self) -> tuple[float, float, float, float]:
        return (self.param1, self.param2, self.param3, self.param4)

    def same_as(
        self, other: MissionItem, *, ignore_current: bool = True, nan_as_zero: bool = False
    ) -> bool:
        """Equal field by field, NaN equal to NaN (and to 0.0 with ``nan_as_zero``, as ArduPilot
        downloads it); float fields compared at float32 precision."""

        def feq(a: float, b: float) -> bool:
            a32, b32 = f32(a), f32(b)
            if nan_as_zero:
                a32 = 0.0 if math.isnan(a32) else a32
                b32 = 0.0 if math.isnan(b32) else b32
            return (math.isnan(a32) and math.isnan(b32)) or a32 == b32

        return (
            self.seq == other.seq
            and self.command == other.command
            and self.frame == other.frame
            and all(feq(a, b) for a, b in zip(self.params, other.params, strict=True))
            and self.x == other.x
            and self.y == other.y
            and feq(self.z, other.z)
            and (ignore_current or self.current == other.current)
            and self.autocontinue == other.autocontinue
            and self.mission_type == other.mission_type
        )


def missions_equal(
    a: Sequence[MissionItem],
    b: Sequence[MissionItem],
    *,
    ignore_current: bool = True,
    nan_as_zero: bool = False,
) -> bool:
    """Whether two missions are the same item for item (see :meth:`MissionItem.same_as`)."""
    return len(a) == len(b) and all(
        x.same_as(y, ignore_current=ignore_current, nan_as_zero=nan_as_zero)
        for x, y in zip(a, b, strict=True)
    )
