"""``swarmplan bench exact``: the exact planner's proof times on its target cases.

Cases (docs/objective.md, issue 9): the paper's scenario with U = 4, 5, 6, 7 (target: ``optimal_proven``
within 60 s on one core) and the 8x8 / U = 7 and 10x10 / U = 10 scenarios of ``scenarios/``
(target: gap <= 1 % within 120 s). Each case is solved once, with one CP-SAT worker, from the
scenario's initial state; the JSON has each case's ``solve_s``, ``optimal_proven``, ``gap``,
``objective_j`` and ``bound_j``, whether it met its target, the best plan before the full
search (``hint_from``), the solver's notes and the 1-minute load average before and after the case.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

__all__ = ["CASES", "register", "run"]

_SCEN = Path(__file__).resolve().parent.parent / "scenarios"

#: name -> (scenario file or None for the paper's, U, time limit s, target)
CASES: dict[str, tuple[str | None, int, float, str]] = {
    "paper-u4": (None, 4, 60.0, "proven"),
    "paper-u5": (None, 5, 60.0, "proven"),
    "paper-u6": (None, 6, 60.0, "proven"),
    "paper-u7": (None, 7, 60.0, "proven"),
    "grid-8x8-u7": ("grid-8x8-u7.yaml", 7, 120.0, "gap<=1%"),
    "grid-10x10-u10": ("grid-10x10-u10.yaml", 10, 120.0, "gap<=1%"),
}


def run(
    *, cases: list[str] | None = None, time_scale: float = 1.0, workers: int = 1
) -> dict[str, Any]:
    """Solve each case; ``time_scale`` multiplies every time limit (0.1 for a smoke run)."""
    from planner.base import SwarmState, state_to_core
    from planner.exact.planner import solve_cpsat
    from sim.config import load_scenario
    from sim.model import SystemModel

    out: dict[str, Any] = {}
    for name in cases or list(CASES):
        if name not in CASES:
            raise KeyError(f"unknown case {name!r}; choose from {', '.join(CASES)}")
        fname, n_uav, limit_s, target = CASES[name]
        sc = load_scenario(None if fname is None else _SCEN / fname).with_uavs(n_uav)
        core = state_to_core(SystemModel.from_scenario(sc), SwarmState.initial(sc))
        load_before = os.getloadavg()[0]
        res = solve_cpsat(core, 0, time_limit_s=limit_s * time_scale, workers=workers)
        gap = res.gap
        met = res.optimal_proven if target == "proven" else gap is not None and gap <= 0.01
        out[name] = {
            "grid": [sc.grid.rows, sc.grid.cols],
            "n_uav": n_uav,
            "time_limit_s": limit_s * time_scale,
            "solve_s": round(res.solve_s, 2),
            "optimal_proven": res.optimal_proven,
            "gap": gap,
            "objective_j": res.objective_j,
            "bound_j": res.bound_j,
            "status": res.status,
            "target": target,
            "met": bool(met),
            "hint_from": res.hint_from,  # the best plan before the full search
            "notes": list(res.notes),
            # the machine's 1-minute load average before and after (timings are noisy under load)
            "load_1min": [round(load_before, 2), round(os.getloadavg()[0], 2)],
        }
    return {"workers": workers, "cases": out}


def _main(args: argparse.Namespace) -> int:
    from sim.errors import SwarmplanError
    from sim.jsonio import dumps

    try:
        out = run(
            cases=args.cases.split(",") if args.cases else None,
            time_scale=args.time_scale,
            workers=args.workers,
        )
    except KeyError as err:
        raise SwarmplanError(str(err.args[0])) from None
    print(dumps(out, indent=None if args.json else 2))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("exact", help="exact planner: proof time and gap on its target cases")
    p.add_argument("--cases", default=None, help=f"comma-separated subset of {', '.join(CASES)}")
    p.add_argument(
        "--time-scale", type=float, default=1.0, help="multiply every time limit (default 1)"
    )
    p.add_argument("--workers", type=int, default=1, help="CP-SAT workers (default 1: one core)")
    p.add_argument("--json", action="store_true", help="one-line JSON")
    p.set_defaults(func=_main)
