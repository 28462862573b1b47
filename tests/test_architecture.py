"""The one-way dependency direction of STYLE.md, read from the imports of every module."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = {
    "sim": {"planner", "mavlink_bridge", "api"},
    "planner": {"mavlink_bridge", "api"},
    "mavlink_bridge": {"planner", "api"},
    "benchmarks": {"api"},
}


def imported_packages(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


def test_dependency_direction():
    bad = []
    for pkg, forbidden in FORBIDDEN.items():
        for f in (ROOT / pkg).rglob("*.py"):
            hits = imported_packages(f) & forbidden
            if hits:
                bad.append(f"{f.relative_to(ROOT)} imports {sorted(hits)}")
    assert not bad, bad


def test_model_outside_emulator_never_imports_it():
    bad = []
    for f in (ROOT / "sim").rglob("*.py"):
        if "emulator" in f.parts:
            continue
        tree = ast.parse(f.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.ImportFrom)
                and node.module
                and node.module.startswith("sim.emulator")
            ):
                bad.append(str(f))
            if isinstance(node, ast.Import) and any(
                a.name.startswith(("sim.emulator", "pymavlink")) for a in node.names
            ):
                bad.append(str(f))
    assert not bad, bad


# The pure parts of the ground station and of the emulated vehicle: rules and codecs that a test
# drives without sockets. They must not reach for the transport, the event loop's sockets, or
# the front that wires them (issue 14: one job per part, a thin front).
PURE_PARTS = {
    "mavlink_bridge/codec.py": {"mavlink_bridge.transport", "mavlink_bridge.link", "socket"},
    "mavlink_bridge/membership.py": {"mavlink_bridge.transport", "mavlink_bridge.link", "socket"},
    "mavlink_bridge/readiness.py": {"mavlink_bridge.transport", "mavlink_bridge.link", "socket"},
    "mavlink_bridge/telemetry.py": {"mavlink_bridge.transport", "mavlink_bridge.link", "socket"},
    "mavlink_bridge/commands.py": {"mavlink_bridge.transport", "mavlink_bridge.link", "socket"},
    "sim/emulator/firmware.py": {"sim.emulator.vehicle", "sim.emulator.swarm", "socket"},
    "sim/emulator/telemetry.py": {"sim.emulator.swarm", "socket"},
    "sim/emulator/commands.py": {"sim.emulator.swarm", "socket"},
    "api/homing.py": {"mavlink_bridge", "api.control", "api.link", "sqlmodel", "fastapi"},
    # the parts of the emulated vehicle never reach for the front that wires them
    "sim/emulator/fleet.py": {"sim.emulator.vehicle", "sim.emulator.swarm", "socket"},
    "sim/emulator/vehicle_io.py": {"sim.emulator.vehicle", "sim.emulator.swarm", "socket"},
    "sim/emulator/params.py": {"sim.emulator.vehicle", "sim.emulator.swarm", "socket"},
    "sim/emulator/flight.py": {"sim.emulator.vehicle", "sim.emulator.swarm", "socket"},
    "sim/emulator/sequencer.py": {"sim.emulator.vehicle", "sim.emulator.swarm", "socket"},
    # nor do the ground station's (the link's socket stays in the transport)
    "mavlink_bridge/ingest.py": {"mavlink_bridge.link", "socket"},
    "mavlink_bridge/roster.py": {"mavlink_bridge.link", "mavlink_bridge.transport", "socket"},
    "mavlink_bridge/operations.py": {"mavlink_bridge.link", "mavlink_bridge.transport", "socket"},
    "mavlink_bridge/safety.py": {"mavlink_bridge.link", "mavlink_bridge.transport", "socket"},
}


def _imported_modules(path: Path) -> set[str]:
    """Every module a file imports at run time (imports under ``if TYPE_CHECKING:`` excluded)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    typing_only: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            typing_only |= {id(n) for sub in node.body for n in ast.walk(sub)}
    out = set()
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_pure_parts_stay_pure():
    bad = []
    for rel, forbidden in PURE_PARTS.items():
        mods = _imported_modules(ROOT / rel)
        hits = sorted(m for m in mods if any(m == f or m.startswith(f + ".") for f in forbidden))
        if hits:
            bad.append(f"{rel} imports {hits}")
    assert not bad, bad


#: the split god objects (issue 14): the fronts and every part stay under ~300 lines a class
SPLIT_FILES = [
    "sim/emulator/vehicle.py",
    "sim/emulator/vehicle_io.py",
    "sim/emulator/params.py",
    "sim/emulator/flight.py",
    "sim/emulator/sequencer.py",
    "sim/emulator/fleet.py",
    "mavlink_bridge/link.py",
    "mavlink_bridge/ingest.py",
    "mavlink_bridge/roster.py",
    "mavlink_bridge/operations.py",
]


def test_no_split_class_grows_back_past_300_lines():
    big = []
    for rel in SPLIT_FILES:
        tree = ast.parse((ROOT / rel).read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and node.end_lineno - node.lineno + 1 > 300:
                big.append(
                    f"{rel}: class {node.name} has {node.end_lineno - node.lineno + 1} lines"
                )
    assert not big, big
