"""Shared checks of the planner tests."""

from __future__ import annotations

from planner.base import Plan


def assert_legal(plan: Plan) -> None:
    """Adjacent moves, inside the grid, no two UAVs in one cell in any slot."""
    rows, cols = plan.grid
    tracks = [u.cells for u in plan.uavs]
    lengths = {len(t) for t in tracks}
    assert len(lengths) == 1, f"tracks of unequal length {lengths}"
    for t in tracks:
        for (r0, c0), (r1, c1) in zip(t, t[1:], strict=False):
            assert 0 <= r1 < rows and 0 <= c1 < cols, (r1, c1)
            assert abs(r1 - r0) + abs(c1 - c0) <= 1, ((r0, c0), (r1, c1))
    for k in range(lengths.pop()):
        cells = [t[k] for t in tracks]
        assert len(set(cells)) == len(cells), f"slot {k}: two UAVs share a cell {cells}"
