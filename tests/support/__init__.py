"""Paths and skip markers the test modules share: ``../shared`` is looked up here, once."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared"
KITTI_SAMPLE = SHARED / "data" / "kitti_odometry_sample"
KITTI_07 = SHARED / "data" / "kitti_odometry_07"


def needs(path: Path, what: str = ""):
    """A skipif marker for tests that read ``path`` under ../shared (absent in a user's clone)."""
    label = f"{what} " if what else ""
    return pytest.mark.skipif(not path.exists(), reason=f"{label}{path} not found: ../shared is not beside this clone")
