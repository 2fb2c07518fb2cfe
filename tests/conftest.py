"""Shared test set-up: a fixed terminal width for rich, the shared-data location."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("COLUMNS", "200")
os.environ.setdefault("NO_COLOR", "1")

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
