"""Telemetry -> visits of one mission: :func:`observe` feeds one sample of a vehicle to its
track in a :class:`~api.mission.run.MissionRun` (no I/O; split from :mod:`api.mission.run`, which holds the
visit itself, its energy and demand).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from api.fleet.interface import VehicleView
from api.mission.tracks import UavState, UavTrack

if TYPE_CHECKING:  # the run calls in here; only its type is needed
    from api.mission.run import MissionRun

__all__ = ["observe"]

#: visits of one witness kept waiting for the other's (:func:`observe`)
_UNMATCHED_MAX = 16


def _remember(cells: list[int], c: int) -> None:
    cells.append(c)
    del cells[:-_UNMATCHED_MAX]


def observe(run: MissionRun, t: UavTrack, v: VehicleView) -> list[int]:
    """Feed one telemetry sample; returns the flat cells visited since the last one.

    Two witnesses of a visit: the path between the last two position samples passing a
    cell's centre, and the autopilot's MISSION_ITEM_REACHED of the cell's waypoint
    (``v.reached_cells``). Positions see a visit as it happens; a reached item is what
    samples taken too far apart (a busy ground station samples once a tick, and a UAV can
    fly out of a cell and back between two) cannot miss. A visit counts once: one seen by
    one witness waits (the last :data:`_UNMATCHED_MAX` of them) for the other to confirm
    it, and, as for positions, a reached item of the cell the UAV is in is no new visit.
    A visit from a reached item ends the sampled path there: the positions, which lag, do
    not count again the cells the UAV left before it."""
    out = _observe_positions(run, t, v)
    reached = v.reached_cells
    if t.reached_seen is None or t.reached_seen > len(reached):
        t.reached_seen = len(reached)  # the items reached before this track began
    new = reached[t.reached_seen :]
    t.reached_seen = len(reached)
    if t.state != UavState.FLYING:
        return out
    for r, c in new:
        f = run.flat(int(r), int(c))
        if f in t.pos_unmatched:  # the positions saw it first
            t.pos_unmatched.remove(f)
            continue
        if f == t.cell:
            continue
        run.visit(t, f)
        out.append(f)
        _remember(t.reached_unmatched, f)
        t.last_xy = None  # the next sample's path starts there: not back across the last cell
    return out


def _observe_positions(run: MissionRun, t: UavTrack, v: VehicleView) -> list[int]:
    if v.lat_deg is None or v.lon_deg is None:
        return []
    x, y = run.local(v.lat_deg, v.lon_deg)
    alt = v.relative_altitude_m or 0.0
    high = alt >= 0.5 * run.scenario.uav.altitude_m
    prev = t.last_xy
    t.last_xy = (x, y)
    if t.state != UavState.FLYING or not high:
        return []
    t.airborne_seen = True
    if prev is None:
        prev = (x, y)
    p0 = np.asarray(prev)
    d = np.asarray((x, y)) - p0
    rel = run.centres - p0
    seg2 = float(d @ d)
    s = np.clip(rel @ d / seg2, 0.0, 1.0) if seg2 > 1e-12 else np.zeros(len(rel))
    closest = p0 + s[:, None] * d
    dist = np.linalg.norm(run.centres - closest, axis=1)
    hits = np.flatnonzero(dist <= run.radius_m)
    out = []
    for c in hits[np.argsort(s[hits], kind="stable")]:
        c = int(c)
        if c in t.reached_unmatched:  # its reached item came first and counted it
            t.reached_unmatched.remove(c)
            continue
        if c != t.cell:
            run.visit(t, c)
            out.append(c)
            _remember(t.pos_unmatched, c)
    return out
