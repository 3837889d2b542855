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


@pytest.fixture(scope="session")
def rendered(tmp_path_factory):
    """rendered(name, frames=None): the simulator scenario's TUM folder (seed 0), rendered once per
    session: the corridor (548 frames, ~20 s of CPU) and the kidnap sweep are each read by two
    modules. Readers must not write into it (they write their runs elsewhere)."""
    from hetslam.sim import render_scenario

    done: dict[tuple[str, int | None], Path] = {}

    def get(name: str, frames: int | None = None) -> Path:
        if (name, frames) not in done:
            folder = tmp_path_factory.mktemp(f"sim-{name}-{frames or 'all'}")
            done[(name, frames)] = render_scenario(name, folder / "seq", seed=0, frames=frames)
        return done[(name, frames)]

    return get


@pytest.fixture(scope="session")
def kitti07_cli_run(kitti07, tmp_path_factory):
    """`hetslam run` (in-process, mode offline, accel auto) on the 160 KITTI frames with --eval, once
    per session: test_kitti_end_to_end.py checks the run and its files, test_services_kitti.py holds
    the services' ATE against this in-process run's. -> (out folder, stdout)."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("kitti07")
    cmd = [sys.executable, "-m", "hetslam.cli", "run", str(kitti07), "--settings", "KITTI04-12", "--out", str(out),
           "--no-progress", "--eval"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, proc.stdout


@pytest.fixture(scope="session")
def kitti07_map40(kitti07, tmp_path_factory):
    """The first 40 KITTI 07 frames mapped in sync (no loop closing), saved once per session:
    -> (the .hsmap file, the run's Settings). Each reader loads its own copy (load_map), so none sees
    another's changes."""
    from hetslam.io import load_settings, open_dataset
    from hetslam.system.run import resolve_settings, run_dataset

    root = tmp_path_factory.mktemp("kitti07-map40")
    run_dataset(kitti07, root / "run", settings="KITTI04-12", mode="sync", progress=False, max_frames=40,
                loop_closing=False, save_map=root / "map.hsmap")
    cfg = load_settings(resolve_settings(kitti07, "KITTI04-12")).with_image_size(*open_dataset(kitti07).image_size)
    return root / "map.hsmap", cfg
