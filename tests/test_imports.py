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
