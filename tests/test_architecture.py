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
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("sim.emulator"):
                bad.append(str(f))
            if isinstance(node, ast.Import) and any(a.name.startswith(("sim.emulator", "pymavlink")) for a in node.names):
                bad.append(str(f))
    assert not bad, bad
