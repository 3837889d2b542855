"""The SLAM core on the simulator's scenarios, against exact ground truth."""

from __future__ import annotations

import csv
import json

import pytest

from hetslam.eval import evaluate
from hetslam.sim import render_scenario
from hetslam.system.run import run_dataset

pytestmark = pytest.mark.slow


def _run(tmp_path_factory, scenario: str, frames: int):
    root = tmp_path_factory.mktemp(scenario)
    seq = render_scenario(scenario, root / "seq", seed=0, frames=frames)
    summary = run_dataset(seq, root / "out", mode="sync", progress=False)
    with open(root / "out" / "states.csv") as f:
        states = list(csv.DictReader(f))
    return seq, root / "out", summary, states


def _init_model(states) -> str:
    for r in states:
        if r["reason"].startswith("initialized with "):
            return r["reason"].split()[2]
    return ""


def test_planar_scene_initializes_with_homography(tmp_path_factory):
    seq, out, summary, states = _run(tmp_path_factory, "planar", 120)
    assert _init_model(states) == "H"
    result = evaluate(out / "trajectory.tum", seq / "groundtruth.txt")
    assert result["ate_percent"] <= 1.0, result


def test_nonplanar_scene_initializes_with_fundamental_and_tracks_within_one_percent(tmp_path_factory):
    seq, out, summary, states = _run(tmp_path_factory, "nonplanar", 160)
    assert _init_model(states) == "F"
    first = summary.first_ok
    assert first is not None and first < 30
    assert all(r["state"] == "OK" for r in states if int(r["frame"]) > first + 10)
    result = evaluate(out / "trajectory.tum", seq / "groundtruth.txt")
    (out / "eval.json").write_text(json.dumps(result))
    assert result["ate_percent"] <= 1.0, result


def test_static_camera_never_initializes_and_says_why(tmp_path_factory):
    seq, out, summary, states = _run(tmp_path_factory, "static", 40)
    assert summary.tracked == 0
    assert all(r["state"] in ("NOT_INITIALIZED", "INITIALIZING") for r in states)
    assert "no camera motion" in states[-1]["reason"]
