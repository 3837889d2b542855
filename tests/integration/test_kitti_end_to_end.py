"""End to end on 160 real KITTI frames (sequence 07): initialization, tracking, accuracy against ground truth.
The run is the session's `hetslam run --eval` (tests/conftest.py kitti07_cli_run), which
test_services_kitti.py also compares the services against."""

from __future__ import annotations

import csv

import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def kitti_run(kitti07_cli_run):
    return kitti07_cli_run


def test_initializes_early_and_never_loses_track(kitti_run):
    out, _ = kitti_run
    with open(out / "states.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 160
    init = [int(r["frame"]) for r in rows if r["reason"].startswith("initialized with")]
    assert init, "never initialized"
    first = init[0]
    assert first < 20, f"initialized only at frame {first}"
    after = [r for r in rows if int(r["frame"]) > first]
    lost = [(r["frame"], r["state"], r["reason"]) for r in after if r["state"] != "OK"]
    assert not lost, f"tracking not OK after initialization: {lost[:5]}"


def test_ate_within_one_percent_of_distance(kitti_run):
    import json

    out, _ = kitti_run
    result = json.loads((out / "eval.json").read_text())
    assert result["matched_poses"] >= 140
    assert result["ate_percent"] <= 1.0, result
    assert (out / "trajectory.png").stat().st_size > 0
    for name in ("trajectory.tum", "keyframes.tum", "map.ply", "timing.md", "timing.json"):
        assert (out / name).stat().st_size > 0
    t = json.loads((out / "timing.json").read_text())["throughput"]
    assert t["frames"] == 160 and t["video_s"] > 15.0  # 160 frames of KITTI at ~10 frames/s
    assert t["wall_s"] > 0 and t["realtime_factor"] == t["video_s"] / t["wall_s"]
