"""``exact``: the frame's optimal plan, proven, or the best plan found with its bound.

``planner`` (the planner and the CP-SAT solve), ``model`` (the frame's schedule, the size caps,
the time-expanded program), ``plans`` (plans in the program: hints, completion, schedules),
``bounds`` (the walk relaxation and its cuts), ``ladder`` (the entry-profile ladder, walks to
plans, the walk LNS) and ``dp`` (the DP reference and the replay).
"""

from planner.exact.planner import (
    DEFAULT_MAX_MEMORY_MB,
    DEFAULT_MAX_SIZE,
    PROOF_REL_GAP,
    ExactPlanner,
    ExactResult,
    ExactTooLargeError,
    FrameSchedule,
    check_size,
    estimate_size,
    frame_schedule,
    solve_cpsat,
    solve_dp,
)

__all__ = [
    "DEFAULT_MAX_MEMORY_MB",
    "DEFAULT_MAX_SIZE",
    "PROOF_REL_GAP",
    "ExactPlanner",
    "ExactResult",
    "ExactTooLargeError",
    "FrameSchedule",
    "check_size",
    "estimate_size",
    "frame_schedule",
    "solve_cpsat",
    "solve_dp",
]
