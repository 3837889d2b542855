"""What a test needs that the repository does not hold (the real data, a working OpenCL device,
Eclipse Zenoh, an NVIDIA GPU) and what happens without it: the test skips and says why, or, where
HETSLAM_REQUIRE names the need (CI: HETSLAM_REQUIRE=data,opencl,zenoh), it fails, so a CI machine
that lacks something cannot pass by skipping. Importable from every test module (tests/ is on
sys.path through tests/conftest.py)."""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import pytest

NEEDS = ("data", "opencl", "zenoh", "gpu")
REPO = Path(__file__).resolve().parents[1]
# the datasets live outside the repository: ../shared beside the checkout, or HETSLAM_SHARED
SHARED = Path(os.environ["HETSLAM_SHARED"]) if os.environ.get("HETSLAM_SHARED") else REPO.parent / "shared"
KITTI07 = SHARED / "datasets" / "kitti07-000-159"
KITTI07_FILES = ("rgb.txt", "groundtruth.txt", "groundtruth_kitti_format.txt", "rgb/000000.png", "rgb/000159.png")


def required() -> set[str]:
    """The needs HETSLAM_REQUIRE names (comma-separated); an unknown name is an error, so a typo
    cannot switch the check off."""
    names = {s.strip() for s in os.environ.get("HETSLAM_REQUIRE", "").split(",") if s.strip()}
    unknown = sorted(names - set(NEEDS))
    if unknown:
        raise pytest.UsageError(f"HETSLAM_REQUIRE: unknown need {', '.join(unknown)}; known: {', '.join(NEEDS)}")
    return names


def skip_or_fail(need: str, reason: str, module_level: bool = False):
    """Skip with the reason, or fail with it where HETSLAM_REQUIRE names this need."""
    __tracebackhide__ = True  # pytest reports the caller's line, not this one
    assert need in NEEDS, need
    if need in required():
        pytest.fail(f"HETSLAM_REQUIRE={need}: {reason}", pytrace=False)
    pytest.skip(reason, allow_module_level=module_level)


def import_or_skip(module: str, need: str, reason: str):
    """For a test module's top: the imported module, else the whole test module skips with the
    reason (or, under HETSLAM_REQUIRE, fails to collect, naming what is missing)."""
    __tracebackhide__ = True
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        skip_or_fail(need, f"{reason} ({exc})", module_level=True)


def kitti07_missing() -> str:
    """What of the KITTI 07 subset is missing ('' when it is all there)."""
    if not KITTI07.is_dir():
        return "no such folder"
    missing = [f for f in KITTI07_FILES if not (KITTI07 / f).is_file()]
    return f"missing {', '.join(missing)}" if missing else ""


def backend_missing(backend: str) -> str | None:
    """Why an accel backend cannot run here (None: it can)."""
    from hetslam.accel import backend_unavailable_reason

    return backend_unavailable_reason(backend)


def need_of_backend(backend: str) -> str:
    return "gpu" if backend == "cuda" else "opencl"
