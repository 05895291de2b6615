"""Fixtures for the PX4 SITL group: a fresh PX4 per scenario, an independent witness on its GCS link,
and a config for the app's API link. Skipped with the reason where no PX4 SITL is present; with
``PX4_SITL_REQUIRED=1`` (CI, where ../shared/px4-sitl exists) a missing PX4 is a failure instead."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import tomli_w

from tests.px4.sitl import API_URL, Px4Sitl, runnable, sitl_dir
from tests.px4.witness import Witness


@pytest.fixture(scope="session")
def px4_package(tmp_path_factory: pytest.TempPathFactory) -> Path:
    found = sitl_dir()
    if found is None:
        why = "no PX4 SITL: set PX4_SITL_DIR to a directory with run_sih.sh / stop_sih.sh (see docs/px4.md)"
        if os.environ.get("PX4_SITL_REQUIRED") == "1":
            pytest.fail(why)
        pytest.skip(why)
    return runnable(found, tmp_path_factory.mktemp("px4-package"))


@dataclass
class Px4Rig:
    sitl: Px4Sitl
    witness: Witness
    config: Path
    tmp: Path

    def write_config(self, **sections: dict) -> Path:
        data = {
            "vehicle": {"url": API_URL, "connect_timeout_s": 20.0},
            "recorder": {"directory": str(self.tmp / "recordings"), "min_free_disk_mb": 1},
        }
        for name, values in sections.items():
            data[name] = {**data.get(name, {}), **values}
        self.config.write_text(tomli_w.dumps(data))
        return self.config


@pytest.fixture
def px4(px4_package: Path, tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Px4Rig]:
    """A fresh PX4 SITL (PX4 defaults, home here) and a witness that plays the ground station
    (``@pytest.mark.parametrize("px4", [{"gcs": False}], indirect=True)`` for none)."""
    gcs = getattr(request, "param", {}).get("gcs", True)
    sitl = Px4Sitl(px4_package, tmp_path / "px4").start()
    try:
        with Witness(gcs=gcs) as witness:
            rig = Px4Rig(sitl, witness, tmp_path / "flight.toml", tmp_path)
            rig.write_config()
            yield rig
    finally:
        sitl.stop()
