"""``swarmplan bench flown``: what the swarm delivers in the air against what its plan promised.

Each case is a held-out layout of :func:`sim.generator.generate_scenario` (evaluation seeds,
``EVAL_SEED_BASE + k``), flown end to end over REST through ``swarmplan serve``'s own emulator
(a fresh service per case, so that no case inherits another's vehicles or batteries):

1. ``serve --emulate U`` with the case's firmware personality (``px4`` / ``ardupilot``) and
   kinematics (``point`` / ``firmware``), time-accelerated;
2. ``POST /missions`` with the case's grid (cells of the paper's 88 m), strategic cells and
   demands, ``T_max`` and slots ``M``; the service's planner (pomo unless ``--planner``);
3. wait for the mission's end and read ``GET /missions/{id}`` and the first plan
   (``GET /missions/{id}/plan?version=1``).

The layout's grid, strategic demand, M and T_max go through the REST body; its channel preset,
altitude, devices and joins/leaves are not part of the body, so the service's defaults fly them
(the paper's urban channel at 100 m, a fixed swarm).

Per case: the first plan's predicted satisfaction and energy, the flown satisfaction, coverage,
energy (eq. 12 over the cells each vehicle flew, as the service books it), the energy the
batteries lost by the vehicles' own reports (``battery_used_j``: climb, way home and landing
included, which eq. 12 does not count), replans, the end state and its reason, and whether the end was truthful (``completed``
exactly when every strategic demand was met). The summary gives the share of cases that flew at
least the predicted satisfaction (0 units of tolerance), the untruthful ends, and the flown over
predicted energy (IQM and worst, over the cases that flew at least the predicted satisfaction).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks.bench_api import _AUTH, _service, _wait
from planner.experiments.stats import iqm

__all__ = ["register", "run_benchmark", "flown_cases", "mission_body"]

#: every end state of a mission
ENDED = ("completed", "incomplete", "failed", "aborted", "interrupted")
#: the usable battery of the scenario's UAV (J, ``uav.battery_j``), what a battery share is of
BATTERY_J = 360_000.0
#: the paper's cell side (m): a generated grid of rows x cols covers rows*88 m x cols*88 m
CELL_M = 88.0


def flown_cases(
    n: int, *, start: int = 0, min_side: int = 4, max_side: int = 12, u_range=(3, 12)
) -> list[dict[str, Any]]:
    """``n`` held-out cases (evaluation seeds from ``start``) whose grid sides lie in
    ``min_side..max_side`` and whose swarm is in ``u_range``; each ``{"seed", "scenario"}``."""
    from sim.generator import eval_seeds, generate_scenario

    out: list[dict[str, Any]] = []
    k = start
    while len(out) < n and k < start + 50 * max(n, 1):
        (seed,) = eval_seeds(1, start=k)
        k += 1
        sc = generate_scenario(seed)
        r, c = sc.grid.rows, sc.grid.cols
        if not (min_side <= r <= max_side and min_side <= c <= max_side):
            continue
        u = int(min(max(sc.uav.count, u_range[0]), u_range[1]))
        if u > (r * c) // 3:
            continue
        out.append({"seed": seed, "scenario": sc, "n_uav": u})
    return out


def mission_body(case: dict[str, Any], *, planner: str | None) -> dict[str, Any]:
    """The ``POST /missions`` body of a case."""
    sc = case["scenario"]
    body: dict[str, Any] = {
        "name": f"flown gen-{case['seed']}",
        "area": {"width_m": sc.grid.cols * CELL_M, "height_m": sc.grid.rows * CELL_M},
        "grid": {"rows": sc.grid.rows, "cols": sc.grid.cols},
        "strategic": [{"cell": list(s.cell), "demand": int(s.demand)} for s in sc.strategic],
        "t_max_s": float(sc.mission.t_max_s),
        "slots": int(sc.mission.slots),
        "n_vehicles": case["n_uav"],
    }
    if planner:
        body["planner"] = planner
    return body


def _fly_on(
    base: str,
    case: dict[str, Any],
    *,
    planner: str | None,
    end_timeout_s: float,
    auth: dict[str, str] | None,
    row: dict[str, Any],
) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """POST the case's mission to the service at ``base`` and wait for its end: (first plan,
    mission), or None with ``row["error"]`` set."""
    import httpx

    def n_on_link() -> int:
        return int(httpx.get(f"{base}/health", headers=auth, timeout=10).json()["vehicles"])

    _wait(lambda: n_on_link() >= case["n_uav"], 60, "the vehicles on the link", 0.2)

    def batteries() -> dict[int, float]:
        vs = httpx.get(f"{base}/vehicles", headers=auth, timeout=10).json()["data"]
        return {v["sysid"]: v["battery_fraction"] for v in vs if v["battery_fraction"] is not None}

    before = batteries()
    r = httpx.post(
        f"{base}/missions", json=mission_body(case, planner=planner), headers=auth, timeout=120
    )
    if r.status_code != 201:
        row.update(error=f"POST /missions answered {r.status_code}: {r.text[:300]}")
        return None
    mid = r.json()["id"]
    row["mission_id"] = mid
    plan = httpx.get(
        f"{base}/missions/{mid}/plan", params={"version": 1}, headers=auth, timeout=30
    ).json()["plan"]

    def mission() -> dict[str, Any]:
        return dict(httpx.get(f"{base}/missions/{mid}", headers=auth, timeout=30).json())

    try:
        m = _wait(
            lambda: (x := mission())["state"] in ENDED and x,
            end_timeout_s + 30,
            "the mission to end",
            0.5,
        )
    except TimeoutError:
        m = mission()
        row["stuck"] = True
    after = batteries()
    flown = {u["sysid"] for u in m["uavs"]}
    # what the batteries lost, as the vehicles report it: the whole flight, the climb, the
    # way home and the landing included (eq. 12 counts the moves between cells only)
    row["battery_drop"] = round(
        sum(max(0.0, before[s] - after[s]) for s in flown if s in before and s in after), 4
    )
    return plan, m


def _units(m: dict[str, Any]) -> tuple[int, int]:
    """(demand units met, units in all) of a mission's public view."""
    total = sum(int(s["demand"]) for s in m["strategic"])
    left = sum(int(r.get("remaining", 0)) for r in m.get("remaining_demand", []))
    return total - left, total


def fly_case(
    case: dict[str, Any],
    *,
    firmware: str,
    kinematics: str,
    speedup: float,
    planner: str | None,
    end_timeout_s: float,
    tmp: Path,
    url: str | None = None,
    auth: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Fly one case through a fresh ``serve --emulate U`` (or, with ``url``, through a running
    service and the vehicles on its link); its row of the report."""

    env = {
        "SWARMPLAN_EMULATE": str(case["n_uav"]),
        "SWARMPLAN_EMULATOR_SPEEDUP": str(speedup),
        "SWARMPLAN_FIRMWARE": firmware,
        "SWARMPLAN_KINEMATICS": kinematics,
        "SWARMPLAN_MISSION_TIMEOUT_S": str(end_timeout_s),
        "SWARMPLAN_PLANNER": planner or "pomo",
    }
    sc = case["scenario"]
    row: dict[str, Any] = {
        "case": f"gen-{case['seed']}",
        "grid": [sc.grid.rows, sc.grid.cols],
        "n_uav": case["n_uav"],
        "firmware": firmware,
        "kinematics": kinematics,
    }
    t0 = time.monotonic()
    if url is not None:
        out = _fly_on(url, case, planner=planner, end_timeout_s=end_timeout_s, auth=auth, row=row)
    else:
        with _service(tmp, env_extra=env, start_timeout_s=180.0) as (base, _mav_port, _pid):
            out = _fly_on(
                base, case, planner=planner, end_timeout_s=end_timeout_s, auth=_AUTH, row=row
            )
    if out is None:
        return row
    plan, m = out
    pred = plan.get("predicted", {})
    met, total = _units(m)
    row.update(
        predicted_satisfaction=round(float(pred.get("demand_satisfaction", 0.0)), 4),
        predicted_energy_j=round(float(pred.get("energy_j", 0.0)), 1),
        predicted_j=plan.get("predicted_return"),
        flown_satisfaction=round(float(m["demand_satisfaction"]), 4),
        flown_units=met,
        demand_units=total,
        coverage=round(float(m["coverage"]), 4),
        energy_j=round(float(m["energy_j"]), 1),
        battery_used_j=round(row.pop("battery_drop", 0.0) * BATTERY_J, 1),
        replans=int(m["replans"]),
        state=m["state"],
        reason=m["reason"],
        wall_s=round(time.monotonic() - t0, 1),
    )
    row["truthful_end"] = (m["state"] == "completed") == (met == total)
    row["flew_predicted"] = (
        row["flown_satisfaction"] >= row["predicted_satisfaction"] - 1e-9 and m["state"] in ENDED
    )
    if not row["flew_predicted"] or not row["truthful_end"]:
        row["events"] = [f"{e['kind']}: {e['reason']}"[:160] for e in m.get("events", [])][-60:]
    return row


def _ratio_iqm(rows: list[dict[str, Any]], key: str) -> float | None:
    xs = [r[key] / r["predicted_energy_j"] for r in rows if r.get("predicted_energy_j", 0) > 0]
    return round(iqm(xs), 4) if xs else None


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if "error" not in r]
    flew = [r for r in ok if r["flew_predicted"]]
    ratios = [
        r["energy_j"] / r["predicted_energy_j"] for r in flew if r.get("predicted_energy_j", 0) > 0
    ]
    return {
        "cases": len(rows),
        "errors": len(rows) - len(ok),
        "share_flew_predicted": round(len(flew) / len(rows), 4) if rows else None,
        "untruthful_ends": sum(1 for r in ok if not r["truthful_end"]),
        "stuck": sum(1 for r in ok if r.get("stuck")),
        "iqm_flown_over_predicted_energy": _ratio_iqm(flew, "energy_j"),
        "worst_flown_over_predicted_energy": None if not ratios else round(max(ratios), 4),
        "iqm_battery_over_predicted_energy": _ratio_iqm(flew, "battery_used_j"),
        "min_flown_satisfaction": min((r["flown_satisfaction"] for r in ok), default=None),
    }


def run_benchmark(
    *,
    cases: int = 6,
    start: int = 0,
    firmwares: tuple[str, ...] = ("px4", "ardupilot"),
    kinematics: tuple[str, ...] = ("point", "firmware"),
    speedup: float = 20.0,
    planner: str | None = None,
    end_timeout_s: float = 300.0,
    max_side: int = 12,
    progress: Any = None,
    url: str | None = None,
    key: str | None = None,
    n_uav: int | None = None,
) -> dict[str, Any]:
    """Fly ``cases`` held-out layouts, each under every (firmware, kinematics) pair, in turn:
    the configurations alternate case by case so that a short run covers all of them."""
    combos = [(f, k) for f in firmwares for k in kinematics]
    layouts = flown_cases(cases, start=start, max_side=max_side)
    if n_uav is not None:  # the vehicles a running service has (real autopilots)
        layouts = [{**c, "n_uav": n_uav} for c in layouts]
    auth = {"Authorization": f"Bearer {key}"} if key else None
    rows = []
    with tempfile.TemporaryDirectory(prefix="swarmplan-bench-flown-") as tmp:
        for i, case in enumerate(layouts):
            fw, kin = combos[i % len(combos)]
            try:
                row = fly_case(
                    case,
                    firmware=fw,
                    kinematics=kin,
                    speedup=speedup,
                    planner=planner,
                    end_timeout_s=end_timeout_s,
                    tmp=Path(tmp),
                    url=url,
                    auth=auth,
                )
            except (TimeoutError, RuntimeError, OSError) as err:  # one case, not the run
                sc = case["scenario"]
                row = {
                    "case": f"gen-{case['seed']}",
                    "grid": [sc.grid.rows, sc.grid.cols],
                    "n_uav": case["n_uav"],
                    "firmware": fw,
                    "kinematics": kin,
                    "error": str(err),
                }
            rows.append(row)
            if progress is not None:
                progress(row)
    by = {}
    for fw, kin in combos:
        sel = [r for r in rows if r["firmware"] == fw and r["kinematics"] == kin]
        if sel:
            by[f"{fw}/{kin}"] = summarize(sel)
    return {"summary": summarize(rows), "by_personality": by, "cases": rows}


def _bench(args: argparse.Namespace) -> int:
    from sim.errors import SwarmplanError

    def progress(row: dict[str, Any]) -> None:
        if not args.json:
            print(json.dumps(row))

    try:
        out = run_benchmark(
            cases=args.cases,
            start=args.start,
            firmwares=tuple(args.firmware.split(",")),
            kinematics=tuple(args.kinematics.split(",")),
            speedup=args.speedup,
            planner=args.planner,
            end_timeout_s=args.end_timeout_s,
            max_side=args.max_side,
            progress=progress,
            url=args.url,
            key=args.key,
            n_uav=args.uavs,
        )
    except (TimeoutError, RuntimeError, OSError) as err:
        raise SwarmplanError(f"bench flown: {err}") from None
    print(json.dumps(out if args.json else out["summary"]))
    return 0


def _csv_of(choices: tuple[str, ...], flag: str):
    def parse(text: str) -> str:
        bad = [p for p in text.split(",") if p not in choices]
        if bad or not text:
            raise argparse.ArgumentTypeError(
                f"{flag}: {','.join(bad) or text!r} unknown; give a comma list of {', '.join(choices)}"
            )
        return text

    return parse


def _positive_int(flag: str, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{flag}: {text!r} is not a whole number") from None
        if not 1 <= v <= hi:
            raise argparse.ArgumentTypeError(f"{flag}: {v} is out of range; allowed 1..{hi}")
        return v

    return parse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "flown", help="held-out layouts flown end to end over REST: flown vs predicted"
    )
    p.add_argument(
        "--cases", type=_positive_int("--cases", 500), default=6, help="layouts (default 6)"
    )
    p.add_argument(
        "--start", type=int, default=0, help="first evaluation case k (seed EVAL_SEED_BASE + k)"
    )
    p.add_argument(
        "--firmware",
        type=_csv_of(("px4", "ardupilot"), "--firmware"),
        default="px4,ardupilot",
        help="emulator personalities, comma list (default px4,ardupilot)",
    )
    p.add_argument(
        "--kinematics",
        type=_csv_of(("point", "firmware"), "--kinematics"),
        default="point,firmware",
        help="emulator kinematics, comma list (default point,firmware)",
    )
    p.add_argument(
        "--speedup", type=float, default=20.0, help="emulator time acceleration (default 20)"
    )
    p.add_argument("--planner", default=None, help="planner (default: pomo)")
    p.add_argument(
        "--max-side", type=_positive_int("--max-side", 12), default=12, help="largest grid side"
    )
    p.add_argument(
        "--end-timeout-s",
        type=float,
        default=300.0,
        help="the service's mission time bound, wall seconds (default 300)",
    )
    p.add_argument(
        "--url",
        default=None,
        help="fly through this running service (e.g. one linked to SITL autopilots) instead of a "
        "fresh serve --emulate per case; --firmware/--kinematics then only label the rows",
    )
    p.add_argument("--key", default=None, help="the running service's API key (with --url)")
    p.add_argument(
        "--uavs",
        type=_positive_int("--uavs", 64),
        default=None,
        help="fly every case with this many vehicles (with --url: the vehicles on its link)",
    )
    p.add_argument("--json", action="store_true", help="print the whole report as one JSON object")
    p.set_defaults(func=_bench)
