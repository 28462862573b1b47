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
    "api/mission/homing.py": {
        "mavlink_bridge",
        "api.mission.control",
        "api.fleet.bridge",
        "sqlmodel",
        "fastapi",
    },
    # the parts of the emulated vehicle never reach for the front that wires them
    "sim/emulator/fleet_arrays.py": {"sim.emulator.vehicle", "sim.emulator.swarm", "socket"},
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

#: the parts of the control center (issue 14): none reaches for the front that wires them
#: (api/mission/control.py), and none knows HTTP -- they raise the domain errors of api/errors.py, which
#: is the one place that maps them to problems
API_PARTS = [
    "api/store/mission_store.py",
    "api/mission/planner_pool.py",
    "api/mission/launcher.py",
    "api/mission/flights.py",
    "api/mission/decisions.py",
    "api/mission/operator_actions.py",
    "api/mission/reconciler.py",
    "api/fleet/frames.py",
    "api/tasks.py",
    "api/mission/run.py",
    "api/mission/tracks.py",
    "api/mission/visits.py",
    "api/mission/homing.py",
    "api/hub.py",
    "api/fleet/interface.py",
]
PURE_PARTS.update(
    {rel: {"api.mission.control", "api.problems", "api.routes", "fastapi"} for rel in API_PARTS}
)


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
    "sim/emulator/fleet_arrays.py",
    "mavlink_bridge/link.py",
    "mavlink_bridge/ingest.py",
    "mavlink_bridge/roster.py",
    "mavlink_bridge/operations.py",
    "planner/experiments/paper/run.py",
    "planner/experiments/paper/jobs.py",
    "planner/experiments/paper/report.py",
    "planner/experiments/heldout/run.py",
    "planner/experiments/heldout/report.py",
    "planner/experiments/heldout/jobs.py",
    "planner/experiments/heldout/policies.py",
    "planner/exact/bounds.py",
    "planner/exact/ladder.py",
    "planner/exact/plans.py",
    "api/mission/control.py",
    *API_PARTS,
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


def test_no_split_file_grows_back_past_500_lines():
    big = []
    for rel in SPLIT_FILES:
        n = len((ROOT / rel).read_text(encoding="utf-8").splitlines())
        if n > 500:
            big.append(f"{rel} has {n} lines")
    assert not big, big


def test_the_api_core_raises_no_http_errors():
    """The parts raise domain errors (api/errors.py); only the routes speak HTTP (issue 14 §5)."""
    bad = []
    for rel in ["api/mission/control.py", *API_PARTS]:
        tree = ast.parse((ROOT / rel).read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.Raise) and node.exc is not None:
                call = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
                name = getattr(call, "id", None) or getattr(call, "attr", None)
                if name in ("Problem", "HTTPException"):
                    bad.append(f"{rel}:{node.lineno} raises {name}")
    assert not bad, bad


# ---------------------------------------------------------------------------- import circles
#: the packages whose modules must not import each other in a circle
PACKAGES = ("sim", "planner", "mavlink_bridge", "api", "benchmarks")


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (getattr(test, "id", None) or getattr(test, "attr", None)) == "TYPE_CHECKING"


def _runtime_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    """Every import a module can run: its top level and the bodies of its functions and
    classes (an import inside a function is a dependency too, taken later), but not the body
    of ``if TYPE_CHECKING:`` (its ``else`` runs)."""
    out: list[ast.Import | ast.ImportFrom] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            out.append(node)
            return
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for sub in node.orelse:
                visit(sub)
            return
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def import_graph(root: Path, packages: tuple[str, ...]) -> dict[str, set[str]]:
    """module -> the modules of ``packages`` it imports (:func:`_runtime_imports`; relative
    imports resolved). ``from a import b`` names the module ``a.b`` when there is one, else
    ``a``."""
    files = {_module_name(root, f): f for pkg in packages for f in (root / pkg).rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, f in files.items():
        here = name.split(".") if f.name == "__init__.py" else name.split(".")[:-1]
        deps: set[str] = set()
        for node in _runtime_imports(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                deps |= {a.name for a in node.names if a.name in files}
                continue
            if node.level:
                base = here[: len(here) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                if f"{mod}.{a.name}" in files:
                    deps.add(f"{mod}.{a.name}")
                elif mod in files:
                    deps.add(mod)
        deps.discard(name)
        graph[name] = deps
    return graph


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles: list[list[str]] = []
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    circles.append(sorted(comp))
    return circles


def test_the_circle_finder_finds_a_circle(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg.b import x\n")
    (pkg / "b.py").write_text("from . import c\nx = 1\n")
    (pkg / "c.py").write_text("import pkg.a\n")
    (pkg / "d.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import e\n"
        "def f():\n    from pkg import a\n"
    )
    (pkg / "e.py").write_text("from pkg import d\n")
    # a circle through a function-level import and a relative import from a sub-package
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "f.py").write_text("class F:\n    def g(self):\n        from ..g import y\n")
    (pkg / "g.py").write_text("from pkg.sub import f\ny = 1\n")
    graph = import_graph(tmp_path, ("pkg",))
    assert graph["pkg.d"] == {"pkg.a"} and graph["pkg.e"] == {"pkg.d"}
    assert graph["pkg.sub.f"] == {"pkg.g"} and graph["pkg.g"] == {"pkg.sub.f"}
    assert import_circles(graph) == [["pkg.a", "pkg.b", "pkg.c"], ["pkg.g", "pkg.sub.f"]]


#: circles known and owned elsewhere, each exactly as :func:`import_circles` reports it
ALLOWED_CIRCLES: list[list[str]] = []


def test_no_import_circles():
    """No two modules import each other, directly or round a longer circle, at module level or
    inside a function (issue 14 §4: farm-studio found formats<->mission, link<->transfer,
    emulator/control<->emulator/swarm; issue 26: sim/config<->config_checks<->geo and
    emulator/fleet_arrays->telemetry->vehicle_core)."""
    circles = import_circles(import_graph(ROOT, PACKAGES))
    circles = [c for c in circles if c not in ALLOWED_CIRCLES]
    assert not circles, circles
