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
