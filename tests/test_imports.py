"""Every module imports on a machine without hardware (no camera, no autopilot, no GPU)."""

import importlib
import pkgutil

import flight_app


def test_every_module_imports():
    names = [
        m.name for m in pkgutil.walk_packages(flight_app.__path__, "flight_app.") if m.name != "flight_app.__main__"
    ]
    assert names
    for name in names:
        importlib.import_module(name)


def test_the_command_line_starts_without_the_heavy_libraries():
    """`flight-app --version` / `--help` must not build the pydantic models or structlog: a fresh
    interpreter imports the CLI and nothing heavy comes with it (each command imports its own)."""
    import subprocess
    import sys

    code = (
        "import sys, flight_app.cli; "
        "print(sorted(m for m in ('pydantic', 'structlog', 'numpy', 'mavsdk', 'cv2', 'httpx') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    version = subprocess.run(
        [sys.executable, "-m", "flight_app", "--version"], capture_output=True, text=True, check=False
    )
    assert version.returncode == 0 and version.stdout.startswith("flight-app ")


# ---------------------------------------------------------------------- the layers
#: Each package (or top-level module) of flight_app and its layer: imports may point to the same
#: layer's own package or to lower layers only. Cores at the bottom, adapters above them, the
#: composition (flight, mission) above those, the commands at the top.
LAYERS = {
    "": 0, "errors": 0, "outcomes": 0, "clock": 0, "geo": 0, "logs": 0, "cells": 0,
    "metrics": 0, "route": 0, "px4_profile": 0,
    "config": 1, "threads": 1, "compute": 1,
    "mapping": 2, "vehicle": 2,
    "sources": 3, "safety": 3,
    "perception": 4, "planning": 4, "sim": 4,
    "recording": 5,
    "flight": 7,
    "mission": 8,
    "testing": 9, "eval": 9, "bench": 10,
    "commands": 11, "cli": 12, "__main__": 13,
}  # fmt: skip


def _import_graph():
    """module -> the flight_app modules it imports (at module level or in a function; not under
    ``if TYPE_CHECKING``)."""
    import ast
    from pathlib import Path

    root = Path(flight_app.__file__).parent

    def name_of(path):
        parts = ["flight_app", *path.relative_to(root).with_suffix("").parts]
        return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)

    def nodes(tree):
        for child in ast.iter_child_nodes(tree):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            yield child
            yield from nodes(child)

    graph = {}
    for path in root.rglob("*.py"):
        targets = set()
        for n in nodes(ast.parse(path.read_text())):
            if isinstance(n, ast.ImportFrom) and n.module and n.module.startswith("flight_app"):
                # `from package import module` imports that module (not the package's own names).
                for alias in n.names:
                    sub = f"{n.module}.{alias.name}"
                    is_module = (root / Path(*sub.split(".")[1:])).with_suffix(".py").is_file()
                    targets.add(sub if is_module else n.module)
            elif isinstance(n, ast.Import):
                targets.update(a.name for a in n.names if a.name.startswith("flight_app"))
        graph[name_of(path)] = targets
    return graph


def _layer(module):
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_imports_point_down_only():
    graph = _import_graph()
    upward = []
    for module, targets in graph.items():
        for target in targets:
            a, b = _layer(module), _layer(target)
            if a != b and LAYERS[b] >= LAYERS[a]:
                upward.append(f"{module} -> {target}")
    assert not upward, upward
    assert set(LAYERS) >= {_layer(m) for m in graph}, "a new package needs its layer here"


def test_no_production_module_imports_the_test_equipment():
    allowed = ("flight_app.testing", "flight_app.bench", "flight_app.commands.bench")  # benchmarks may use fakes
    offenders = [
        f"{m} -> {t}"
        for m, ts in _import_graph().items()
        if not m.startswith(allowed)
        for t in ts
        if t.startswith("flight_app.testing")
    ]
    assert not offenders, offenders


def test_no_import_cycles_between_modules():
    graph = _import_graph()
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in graph.get(m, ()):
            if t not in graph:
                continue
            if state.get(t) == 1:
                cycles.append([*stack[stack.index(t) :], t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    # A package's __init__ re-exporting its own modules is not a cycle of meaning.
    real = [c for c in cycles if not any(x == c[0].rsplit(".", 1)[0] for x in c)]
    assert not real, real


def test_every_error_the_app_defines_has_one_root():
    """FlightAppError is the root of every exception class flight_app defines (private helpers of
    one module, like a retry signal, excepted)."""
    import importlib
    import inspect
    import pkgutil

    from flight_app.errors import FlightAppError

    strays = []
    for info in pkgutil.walk_packages(flight_app.__path__, "flight_app."):
        if info.name.endswith("__main__"):
            continue
        module = importlib.import_module(info.name)
        for name, cls in inspect.getmembers(module, inspect.isclass):
            defined_here = cls.__module__ == info.name and not name.startswith("_")
            if defined_here and issubclass(cls, BaseException) and not issubclass(cls, FlightAppError):
                strays.append(f"{info.name}.{name}")
    assert not strays, strays
