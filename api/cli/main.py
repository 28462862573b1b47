"""The ``swarmplan`` command line: assembles the subcommands of every package.

Each package keeps its own commands in a ``register(subparsers)`` function whose module imports
nothing heavy at import time; benchmarks live in :mod:`benchmarks` and are reached through
``swarmplan bench NAME``. Errors a user can cause are printed as one line, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from sim.errors import SwarmplanError

__all__ = ["main", "build_parser"]

COMMAND_MODULES = (
    "sim.cli",
    "planner.cli",
    "mavlink_bridge.cli",
    "sim.emulator.cli",
    "api.cli.commands",
)
BENCH_MODULES = (
    "benchmarks.bench_env",
    "benchmarks.bench_train",
    "benchmarks.bench_emulator",
    "benchmarks.bench_bridge",
    "benchmarks.bench_api",
    "benchmarks.bench_flown",
    "benchmarks.exact",
)


def _optional(modname: str):
    try:
        return importlib.import_module(modname)
    except ModuleNotFoundError as err:
        if err.name is not None and modname.startswith(err.name):
            return None  # that package has no commands yet
        raise


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarmplan",
        description="Plan and fly data-collection missions for UAV swarms (learned planners over MAVLink).",
    )
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        mod = _optional(name)
        if mod is not None:
            mod.register(sub)
    bench = sub.add_parser("bench", help="benchmarks that print JSON")
    bsub = bench.add_subparsers(dest="bench", metavar="NAME", required=True)
    for name in BENCH_MODULES:
        mod = _optional(name)
        if mod is not None:
            mod.register(bsub)
    for p in _parsers(parser):
        p.allow_abbrev = False  # `--uav 3` is no `--uavs 3`: a flag is named in full
    return parser


def _parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """``parser`` and every subcommand's parser under it."""
    out = [parser]
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                out += _parsers(child)
    return out


def _command_parser(
    parser: argparse.ArgumentParser, args: argparse.Namespace
) -> argparse.ArgumentParser:
    """The parser of the (sub)command ``args`` ran: its usage is the one to show."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            chosen = getattr(args, action.dest, None)
            if chosen in action.choices:
                return _command_parser(action.choices[chosen], args)
    return parser


def _one_per_line(err: SwarmplanError) -> bool:
    from api.cli.preflight import SettingsError

    return isinstance(err, SettingsError) and bool(err.problems)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # named by the command that was given, with its usage (not the root's)
        _command_parser(parser, args).error(f"unrecognized arguments: {' '.join(extra)}")
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        rc = args.func(args)
    except SwarmplanError as err:
        lines = list(getattr(err, "problems", None) or []) if _one_per_line(err) else [str(err)]
        for line in lines:
            print(f"swarmplan: error: {line}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head & co.
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("swarmplan: interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
