"""A real PX4 SITL for tests: found through ``PX4_SITL_DIR`` (default ``../shared/px4-sitl`` beside
the repository), started fresh per scenario with its own ``run_sih.sh`` and stopped with
``stop_sih.sh``, so every scenario meets PX4's defaults and a fresh home.

``PX4_SITL_DIR`` may name any directory holding ``run_sih.sh`` / ``stop_sih.sh`` with ``bin/px4`` and
``etc/`` beside them (the shared package, or a PX4 build tree such as
``PX4-Autopilot/build/px4_sitl_default`` with the two scripts copied in). A package whose module
aliases (``bin/px4-<module>``, symbolic links to ``px4`` in a build) were flattened into small text
files by a copy is run from a temporary copy with the links restored; the original is never written.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
API_URL = "udpin://0.0.0.0:14540"  # what PX4's API / offboard link sends to
GCS_PORT = 14550  # PX4's GCS link sends here
PAYLOAD_PORT = 14280  # PX4's onboard payload link listens here


def sitl_dir() -> Path | None:
    """The configured PX4 SITL directory, or None when there is none."""
    raw = os.environ.get("PX4_SITL_DIR")
    path = Path(raw) if raw else REPO.parent / "shared" / "px4-sitl"
    return path if (path / "run_sih.sh").is_file() and (path / "stop_sih.sh").is_file() else None


def _flattened_aliases(bin_dir: Path) -> list[Path]:
    return [
        p
        for p in bin_dir.glob("px4-*")
        if not p.is_symlink() and p.suffix != ".sh" and p.stat().st_size < 16 and p.read_text().strip() == "px4"
    ]


def runnable(path: Path, scratch: Path) -> Path:
    """``path`` itself when it can run as it is, else a copy in ``scratch`` with the aliases linked."""
    if not _flattened_aliases(path / "bin"):
        return path
    copy = scratch / "px4-sitl"
    if not copy.exists():
        shutil.copytree(path, copy, symlinks=True)
        for p in copy.rglob("*"):
            p.chmod(p.stat().st_mode | 0o200)  # the shared copy may have no write bits
        for alias in _flattened_aliases(copy / "bin"):
            alias.unlink()
            alias.symlink_to("px4")
    return copy


class Px4Sitl:
    """One PX4 SITL process: ``start()`` (fresh working directory, waits for "Ready for takeoff"),
    ``stop()``. The log is ``workdir / "px4.log"``."""

    def __init__(self, package: Path, workdir: Path | None = None) -> None:
        self.package = package
        self.workdir = workdir or Path(tempfile.mkdtemp(prefix="px4-sih-"))
        self.pid: int | None = None

    def start(self) -> Px4Sitl:
        out = subprocess.run(
            ["bash", str(self.package / "run_sih.sh"), str(self.workdir)],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
        lines = out.stdout.strip().splitlines()
        if out.returncode != 0 or not lines or not lines[-1].isdigit():
            raise RuntimeError(f"PX4 SITL did not start ({out.returncode}): {out.stderr[-2000:]}")
        self.pid = int(lines[-1])
        return self

    def stop(self) -> None:
        if self.pid is not None:
            subprocess.run(["bash", str(self.package / "stop_sih.sh"), str(self.pid)], capture_output=True, check=False)
            self.pid = None

    def log(self) -> str:
        try:
            return (self.workdir / "px4.log").read_text(errors="replace")
        except OSError:
            return ""

    def __enter__(self) -> Px4Sitl:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
