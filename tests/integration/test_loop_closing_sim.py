"""Loop closing on the simulator against exact ground truth: the loop scenario's revisit is detected
and corrected (Sim(3)-aligned ATE at most a third of the run without loop closing), no loop is
accepted on the nonplanar scenario (no revisit). Three runs of 200-300 frames: minutes."""

from __future__ import annotations

import json

import pytest

from hetslam.eval import evaluate
from hetslam.sim import render_scenario
from hetslam.system.run import run_dataset

pytestmark = pytest.mark.slow

# Known limitation (measured): the core initializes the loop scenario only at frame 20 (frames 0-19 fail
# with 99 < 100 and 81 < 100 matches), so the map starts 24 degrees into the circle and the revisit at
# frames 285-299 overlaps the first keyframes only at the image edge. Candidates are found and pass the
# consistency check from frame 287 on, but no Sim(3) reaches 20 inliers (10-18); with 10 the loop at
# frame 297 was accepted with a Sim(3) 10 degrees off the true relative pose (ATE 6.87 -> 3.78 mm, only
# through the global BA). Strict: these start passing once the map starts at frame 0.
WEAK_REVISIT = pytest.mark.xfail(strict=True, reason="loop scenario's revisit too weak for a 20-inlier Sim(3) "
                                 "while the map starts at frame 20 (see the module comment)")


@pytest.fixture(scope="module")
def loop_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("loop")
    seq = render_scenario("loop", root / "seq", seed=0)
    out = {}
    for name, closing in (("with", True), ("without", False)):
        summary = run_dataset(seq, root / name, mode="sync", progress=False, loop_closing=closing)
        result = evaluate(root / name / "trajectory.tum", seq / "groundtruth.txt")
        (root / name / "eval.json").write_text(json.dumps(result))
        out[name] = (summary, result, root / name)
    return out


@WEAK_REVISIT
def test_loop_is_detected_at_the_revisit_and_corrected(loop_runs):
    summary, result, out = loop_runs["with"]
    loops = json.loads((out / "loops.json").read_text())
    assert len(loops) == 1, loops
    loop = loops[0]
    # the path ends at its first pose; the map starts where initialization succeeded (about frame 20)
    assert loop["frame_index"] >= 270 and loop["loop_frame_index"] <= 60, loop
    assert loop["matches"] >= 40 and loop["global_ba"]
    assert abs(loop["scale"] - 1.0) < 0.2  # a Sim(3) of the small scale drift, not a wild one


@WEAK_REVISIT
def test_loop_closing_cuts_the_ate_to_a_third(loop_runs):
    _, with_lc, _ = loop_runs["with"]
    _, without, _ = loop_runs["without"]
    assert with_lc["matched_poses"] >= 270 and without["matched_poses"] >= 270
    assert with_lc["ate_rmse_m"] <= without["ate_rmse_m"] / 3, (with_lc["ate_rmse_m"], without["ate_rmse_m"])


def test_loop_closing_timing_is_reported(loop_runs):
    _, _, out = loop_runs["with"]
    report = json.loads((out / "timing.json").read_text())
    lc = report["loop_closing"]
    assert lc["candidate_detection"]["count"] >= 50
    assert lc["compute_sim3"]["count"] >= 1  # consistent candidates at the revisit went on to the Sim(3)
    assert "| Loop Closing | Candidate Detection |" in (out / "timing.md").read_text()
    assert not (loop_runs["without"][2] / "loops.json").exists()


def test_no_false_loop_without_a_revisit(tmp_path_factory):
    root = tmp_path_factory.mktemp("nonplanar")
    seq = render_scenario("nonplanar", root / "seq", seed=0)
    summary = run_dataset(seq, root / "out", mode="sync", progress=False, loop_closing=True)
    assert summary.tracked > 150
    assert summary.loops == 0, (root / "out" / "loops.json").read_text()
    report = json.loads((root / "out" / "timing.json").read_text())
    # the detector ran on every keyframe that local mapping kept (a culled one is not looked up)
    processed = report["local_mapping"]["local_mapping_total"]["count"]
    assert processed >= 8 and report["loop_closing"]["candidate_detection"]["count"] >= processed - 2
