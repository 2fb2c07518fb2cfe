"""Shared test set-up: a fixed terminal width for rich, the shared-data location."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("COLUMNS", "200")
os.environ.setdefault("NO_COLOR", "1")
if "COLLIDE_CACHE_DIR" not in os.environ:  # the link-surface cache (isolate.meshes) of this test run, not ~/.cache
    _CACHE = tempfile.mkdtemp(prefix="collide-test-cache-")
    os.environ["COLLIDE_CACHE_DIR"] = _CACHE
    atexit.register(shutil.rmtree, _CACHE, True)

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
FRANKA_TACTILE = SHARED / "datasets" / "franka-tactile"


@pytest.fixture(scope="session")
def panda():
    """The example-robot-data Panda (7 DoF, fingers locked)."""
    from collide.robot import load_robot

    return load_robot("panda")


def requires_franka_tactile() -> pytest.MarkDecorator:
    """Skip unless ../shared/datasets/franka-tactile is present (it is not shipped with the repo)."""
    return pytest.mark.skipif(not FRANKA_TACTILE.is_dir(), reason=f"real dataset not present at {FRANKA_TACTILE}")
