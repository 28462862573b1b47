"""``swarmplan model ...`` and ``swarmplan scenario ...``: the system model for users."""

from __future__ import annotations

import argparse
import sys

__all__ = ["register"]


def _link(args: argparse.Namespace) -> int:
    from sim.config import load_scenario, parse_scenario
    from sim.jsonio import dumps
    from sim.model import link_budget

    sc = load_scenario(args.scenario)
    if args.environment:
        data = sc.model_dump()
        data["channel"]["environment"] = args.environment
        sc = parse_scenario(data)
    problems = []
    if args.horizontal_m < 0:
        problems.append(f"--horizontal-m: {args.horizontal_m} is negative; give a distance >= 0 m")
    if args.altitude_m <= 0:
        problems.append(f"--altitude-m: {args.altitude_m} must be > 0 m")
    if problems:
        from sim.errors import ScenarioError

        raise ScenarioError(problems)
    out = link_budget(horizontal_m=args.horizontal_m, altitude_m=args.altitude_m, scenario=sc)
    if args.json:
        print(dumps(out))
    else:
        for k, v in out.items():
            if k != "inputs":
                print(f"{k:16s} {v}")
    return 0


def _show(args: argparse.Namespace) -> int:
    from sim.config import load_scenario
    from sim.jsonio import dumps

    sc = load_scenario(args.file)
    data = sc.model_dump(mode="json")
    if args.json:
        print(dumps(data))
    else:
        import yaml

        print(yaml.safe_dump(data, sort_keys=False), end="")
    return 0


def _validate(args: argparse.Namespace) -> int:
    from sim.config import scenario_problems

    problems = scenario_problems(args.file)
    if problems:
        print(f"{args.file}: {len(problems)} problem(s)", file=sys.stderr)
        for p in problems:
            print(f"  - {p}", file=sys.stderr)
        return 1
    print(f"{args.file}: valid")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    model = sub.add_parser("model", help="the paper's system model")
    msub = model.add_subparsers(dest="model_cmd", metavar="WHAT", required=True)
    link = msub.add_parser("link", help="link budget of one device-UAV geometry (eqs. 1-7)")
    link.add_argument(
        "--horizontal-m", type=float, required=True, help="ground distance device-UAV (m)"
    )
    link.add_argument(
        "--altitude-m", type=float, required=True, help="UAV altitude above the device (m)"
    )
    link.add_argument(
        "--environment",
        choices=["suburban", "urban", "dense-urban", "high-rise"],
        default=None,
        help="channel preset (default: the scenario's, urban)",
    )
    link.add_argument("--scenario", default=None, help="scenario YAML/JSON for the other values")
    link.add_argument("--json", action="store_true", help="print JSON")
    link.set_defaults(func=_link)

    scen = sub.add_parser("scenario", help="show or validate a scenario file")
    ssub = scen.add_subparsers(dest="scenario_cmd", metavar="WHAT", required=True)
    show = ssub.add_parser("show", help="print the resolved scenario (default: the paper's)")
    show.add_argument("file", nargs="?", default=None)
    show.add_argument("--json", action="store_true")
    show.set_defaults(func=_show)
    val = ssub.add_parser("validate", help="print every problem of a scenario file; exit 1 if any")
    val.add_argument("file")
    val.set_defaults(func=_validate)
