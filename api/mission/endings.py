"""How a mission ends, and the line that says why (issue 22 §3: truthful ends).

``completed`` only when every strategic demand is met; a mission whose vehicles are all done
with demand unmet ends ``incomplete``, its reason naming the unmet cells, the units left and what
cost them (:attr:`MissionRun.setbacks`: a vehicle lost, a battery, a failed or declined replan,
the time bound; or the plan being flown, which predicted them unmet).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from api.mission.tracks import UavState
from api.store.models import MissionState

if TYPE_CHECKING:
    from api.mission.flights import Flights
    from api.mission.run import MissionRun

__all__ = ["unmet_cells", "shortfall", "check_done", "end_at_time_bound"]


def unmet_cells(run: MissionRun) -> list[tuple[tuple[int, int], int]]:
    """((row, col), units) of every strategic cell with demand unmet."""
    return [(run.rc(int(k)), int(run.remaining[k])) for k in np.flatnonzero(run.remaining)]


def shortfall(run: MissionRun) -> str:
    """One line for an ``incomplete`` end: the unmet cells, the units left, and why."""
    cells = ", ".join(f"({r}, {c}) x{k}" for (r, c), k in unmet_cells(run))
    why = list(dict.fromkeys(run.setbacks))
    if run.predicted_unmet_units:
        why.append(
            f"the plan being flown predicted {run.predicted_unmet_units} units unmet "
            "(the frame's slots and T_max do not reach them)"
        )
    if not why:
        why.append("visits the plan predicted were not seen in the vehicles' telemetry")
    return f"{run.unmet_demand()} demand units unmet in {cells}: " + "; ".join(why[-6:])


def _incomplete(flights: Flights, run: MissionRun) -> None:
    flights.finish(
        run,
        MissionState.INCOMPLETE,
        shortfall(run),
        unmet_cells=[[r, c, k] for (r, c), k in unmet_cells(run)],
        unmet_units=run.unmet_demand(),
    )


def check_done(flights: Flights, run: MissionRun) -> None:
    """End the mission once no vehicle is flying or waiting and none is on its way home."""
    if run.mission_id not in flights.runs or run.lock.locked():
        return
    states = [t.state for t in run.uavs.values()]
    if any(s in (UavState.FLYING, UavState.WAITING) for s in states):
        return
    if flights.homes(run).pending(set(run.uavs)):
        return  # a vehicle is still on its way home
    if UavState.FINISHED in states and run.restarts and run.unmet_demand():
        flights.finish(
            run,
            MissionState.INTERRUPTED,
            f"a restart of the service cut into the mission and {run.unmet_demand()} demand "
            "units are unmet with every vehicle done; the figures are the ones observed",
        )
    elif UavState.FINISHED in states and run.unmet_demand():
        _incomplete(flights, run)
    elif UavState.FINISHED in states:
        flights.finish(
            run,
            MissionState.COMPLETED,
            "every strategic demand met; every vehicle finished and is on the ground "
            "(or was handed to the operator)",
        )
    else:
        flights.finish(run, MissionState.FAILED, "every vehicle left the swarm before finishing")


def end_at_time_bound(flights: Flights, run: MissionRun, bound_s: float) -> None:
    """The mission ran past its time bound: ``incomplete`` with demand unmet, else
    ``completed`` (every demand met, the bound said so)."""
    bound = f"the mission ran past its time bound ({bound_s} s)"
    if run.unmet_demand():
        run.setbacks.append(bound)
        _incomplete(flights, run)
    else:
        flights.finish(run, MissionState.COMPLETED, f"every strategic demand met; {bound}")
