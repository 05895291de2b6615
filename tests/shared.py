"""The real things in ../shared (photos, model weights, LLM transcripts) for the tests that use them.

Where ``../shared`` (or ``$SHARED_DIR``) lacks what a test needs, the test is skipped with the reason;
with ``SHARED_REQUIRED=1`` (CI, where ../shared exists) it fails instead: a skip would hide it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def shared_path(relative: str) -> Path:
    root = Path(os.environ.get("SHARED_DIR", str(REPO.parent / "shared")))
    path = root / relative
    if not path.exists():
        message = f"{path} is not here (set SHARED_DIR to the folder with {relative})"
        if os.environ.get("SHARED_REQUIRED") == "1":
            pytest.fail(message)
        pytest.skip(message)
    return path
