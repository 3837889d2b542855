"""Shared test fixtures: where the real datasets live (the `shared` folder beside the repository)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
KITTI07 = SHARED / "datasets" / "kitti07-000-159"


@pytest.fixture(scope="session")
def kitti07() -> Path:
    if not (KITTI07 / "rgb.txt").is_file():
        pytest.skip(f"real KITTI test data not found at {KITTI07} (it lives outside the repository, in ../shared)")
    return KITTI07
