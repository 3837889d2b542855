"""Loop closing on the simulator against exact ground truth: the `corridor` scenario's revisit of its
start is detected and corrected (from the revisit on the camera tracks the first keyframes' map again),
and loop closing pays: with it the Sim(3)-aligned ATE is at most 10 mm and at most 0.4 of the same
run's without it (a third until the local BA's default solver became schur, whose run without loop
closing drifts less: see test_loop_closing_cuts_the_ate). No loop is accepted on the nonplanar scenario (no revisit). Two sync runs of
the 548-frame corridor and one of the 200-frame nonplanar scenario, side by side in two child
processes (tests/side_by_side.py: sync runs repeat frame for frame whatever runs beside them):
~3-5 minutes on 2 cores, ~6-10 one after the other.

The `corridor` scenario (hetslam.sim.scenarios) walks from rest along a corridor round a block,
1.4 laps of a 23.9 m loop: the map initializes at frame ~36, the camera is back at its first pose
at frame 395, then goes on along the first keyframes' part of the corridor for a quarter lap.
Measured (seed 0, sync mode, an earlier tree): one loop at frame 395 onto the first keyframe (frame
32; Sim(3) scale 0.998, 36 of 56 inliers); ATE 11.6 mm with loop closing, 41.2 mm without (ratio
0.28); from the revisit on 12.4 vs 52.5 mm. Before the schur default: 7.69 / 26.4 mm (0.29); with
it 7.70 / 19.9 mm (0.39). On the shorter `orbit` loop the run drifts too little for a third
(3.8 mm without, 3.4 mm with: near the ~3 mm a global BA of its map leaves; docs/evaluation.md).
Where the loop-closed 7.7 mm is (seed 0, this tree): in the first lap's shape (frames before the
loop 8.6 mm, 8.5 aligned on their own; from the loop on 4.9 mm, 2.7 on their own), the same in the
keyframes (8.1 mm) as in every frame (7.7); it is the floor of the map's own observations, not a
global BA that stops short: on the map as the loop's global BA gets it, the same BA started from
every keyframe's ground-truth pose (points refit to it) converges to the same 8.24 mm
keyframe ATE, chi2 14578.6 against 14735.2 at ground truth (seed 1: 7.33 mm, 13686.6 vs 13832.2),
with zero-mean residuals at every pyramid level, 0.43 px RMS at level 0 (FAST corners at integer
pixels: 0.41 px from the rounding alone), and a global BA of the run's final map (165 keyframes)
leaves 8.27 mm. So the ratio follows the open-loop drift, and the bound is 0.4.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from side_by_side import sync_runs_at_once

from hetslam.eval import evaluate
from hetslam.sim import corridor_start_revisit, scenario_poses
from hetslam.sim.scenarios import FPS

pytestmark = pytest.mark.slow

SCENARIO = "corridor"


@pytest.fixture(scope="module")
def sync_runs(tmp_path_factory, rendered):
    """The three sync runs of the module (corridor with and without loop closing, nonplanar with),
    started together; the nonplanar one takes the core that the first finished corridor run frees."""
    root = tmp_path_factory.mktemp("loop")
    corridor, nonplanar = rendered(SCENARIO), rendered("nonplanar")
    runs = {"with": dict(dataset=corridor, out=root / "with", loop_closing=True),
            "without": dict(dataset=corridor, out=root / "without", loop_closing=False),
            "nonplanar": dict(dataset=nonplanar, out=root / "nonplanar", loop_closing=True)}
    summaries = sync_runs_at_once({name: dict(kw, mode="sync", progress=False) for name, kw in runs.items()})
    return {name: (summaries[name], runs[name]["dataset"], runs[name]["out"]) for name in runs}


@pytest.fixture(scope="module")
def loop_runs(sync_runs):
    out = {}
    for name in ("with", "without"):
        summary, seq, run_out = sync_runs[name]
        result = evaluate(run_out / "trajectory.tum", seq / "groundtruth.txt", keep_aligned=True)
        (run_out / "eval.json").write_text(json.dumps({k: v for k, v in result.items() if not k.startswith("_")}))
        out[name] = (summary, result, run_out)
    return out


def _angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1))))


def test_loop_is_detected_at_the_revisit_and_corrected(loop_runs):
    summary, result, out = loop_runs["with"]
    loops = json.loads((out / "loops.json").read_text())
    assert len(loops) == 1 and summary.loops == 1, loops
    loop = loops[0]
    P = scenario_poses(SCENARIO)
    revisit = corridor_start_revisit(len(P))
    # the current keyframe is on the way back over the start, the loop keyframe one of the first ones,
    # and the two cameras really see the same place: within 1.5 m along the corridor, looking within
    # 20 degrees of the same way (measured: frame 395 -> 32, 1.0 m behind it, the same direction)
    assert revisit - 40 <= loop["frame_index"] <= revisit + 20, (loop, revisit)
    assert loop["loop_frame_index"] <= summary.first_ok + 15, loop
    now, then = P[loop["frame_index"]], P[loop["loop_frame_index"]]
    assert np.linalg.norm(now[:3, 3] - then[:3, 3]) < 1.5 and _angle_deg(now[:3, 2], then[:3, 2]) < 20, loop
    assert loop["sim3_inliers"] >= 20 and loop["matches"] >= 40 and loop["global_ba"]
    assert abs(loop["scale"] - 1.0) < 0.05  # the small scale drift of one turn, not a wild one


def _rmse_from(result: dict, first_frame: int) -> float:
    """RMSE of the aligned positions of the frames from first_frame on (evaluate(keep_aligned=True))."""
    gt, est = result["_gt"], result["_est_aligned"]
    after = gt.timestamps >= first_frame / FPS - 1e-6
    err = np.linalg.norm(est.positions_xyz[after] - gt.positions_xyz[after], axis=1)
    return float(np.sqrt(np.mean(err**2)))


def test_after_the_loop_the_camera_is_back_on_its_first_map(loop_runs):
    _, with_lc, _ = loop_runs["with"]
    _, without, _ = loop_runs["without"]
    n = len(scenario_poses(SCENARIO))
    for summary, result, _ in (loop_runs["with"], loop_runs["without"]):
        # initialized early, and (nearly) no frame lost from there on (measured: none lost; the
        # map's first frame, before first_ok, has a pose too)
        assert summary.first_ok <= 60 and result["matched_poses"] >= n - summary.first_ok - 5, (summary, result)
    # from the revisit on, without loop closing the camera tracks a second, drifted copy of the start;
    # with it, the first keyframes' map (measured: 12.4 vs 52.5 mm)
    revisit = corridor_start_revisit(n)
    assert _rmse_from(with_lc, revisit) <= 0.5 * _rmse_from(without, revisit)


def test_loop_closing_cuts_the_ate(loop_runs):
    # over every frame. The bound was a third of the run without (GTSAM local BA: 7.69 vs 26.4 mm,
    # 0.29). With the schur local BA (the default; g2o's LM, all 5 + 10 iterations) the loop-closed
    # ATE is the same, 7.70 mm, and the run without loop closing drifts less, 19.9 mm (0.39); at seed 1
    # both solvers give 7.26 vs 18.5 mm (0.39): the ratio follows the open-loop drift, and the
    # loop-closed ATE is the floor its map's observations allow (module doc). So the loop-closed ATE
    # gets a bound of its own, and the ratio 0.4 (docs/realtime.md).
    _, with_lc, _ = loop_runs["with"]
    _, without, _ = loop_runs["without"]
    assert with_lc["ate_rmse_m"] <= 0.010, with_lc["ate_rmse_m"]
    assert with_lc["ate_rmse_m"] <= 0.4 * without["ate_rmse_m"], (with_lc["ate_rmse_m"], without["ate_rmse_m"])


def test_loop_closing_timing_is_reported(loop_runs):
    _, _, out = loop_runs["with"]
    report = json.loads((out / "timing.json").read_text())
    lc = report["loop_closing"]
    assert lc["candidate_detection"]["count"] >= 30
    assert lc["compute_sim3"]["count"] >= 1 and lc["loop_correction"]["count"] == 1
    assert "| Loop Closing | Candidate Detection |" in (out / "timing.md").read_text()
    assert not (loop_runs["without"][2] / "loops.json").exists()


def test_no_false_loop_without_a_revisit(sync_runs):
    summary, _, out = sync_runs["nonplanar"]
    assert summary.tracked > 150
    assert summary.loops == 0, (out / "loops.json").read_text()
    report = json.loads((out / "timing.json").read_text())
    # the detector ran on every keyframe that local mapping kept (a culled one is not looked up)
    processed = report["local_mapping"]["local_mapping_total"]["count"]
    assert processed >= 8 and report["loop_closing"]["candidate_detection"]["count"] >= processed - 2
