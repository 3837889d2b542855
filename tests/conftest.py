"""Shared test fixtures and the needs switch (tests/needs.py): the real dataset's fixture, and the
`needs_backend(NAME)` marker, which skips a test when that accel backend has no working device here
(or fails it under HETSLAM_REQUIRE=opencl, or =gpu for cuda)."""

from __future__ import annotations

from pathlib import Path

import pytest
from needs import KITTI07, backend_missing, kitti07_missing, need_of_backend, required, skip_or_fail


def pytest_configure(config):
    config.addinivalue_line("markers", "needs_backend(name): the test runs on that accel backend (opencl, fpga, cuda)")
    required()  # an unknown need in HETSLAM_REQUIRE stops the run before any test


def pytest_report_header(config):
    return f"HETSLAM_REQUIRE: {','.join(sorted(required())) or '(none: missing data, OpenCL, Zenoh skip)'}; data: {KITTI07}"


@pytest.fixture(autouse=True)
def _needed_backends(request):
    """The needs_backend marks of a test (a fixture, not a hook, so a skip names the test)."""
    for mark in request.node.iter_markers("needs_backend"):
        backend = mark.args[0]
        why = backend_missing(backend)
        if why:
            skip_or_fail(need_of_backend(backend), f"{backend} backend unavailable: {why}")


@pytest.fixture(scope="session")
def kitti07() -> Path:
    missing = kitti07_missing()
    if missing:
        skip_or_fail("data", f"real KITTI test data not found at {KITTI07} ({missing}; it lives "
                             "outside the repository, in ../shared beside the checkout, or set HETSLAM_SHARED)")  # fmt: skip
    return KITTI07
