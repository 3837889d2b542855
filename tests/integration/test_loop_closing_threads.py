"""Loop closing in its own thread beside local mapping (the concurrent `offline` mode: the mapper's
child process runs local mapping, loop closing and the global BA as threads; hetslam.system.loop_thread)
closes the simulator's corridor loop as the inline sync mode does (tests/integration/test_loop_closing_sim.py):
one loop at the revisit onto one of the first keyframes, its global BA merged after local mapping
went on meanwhile, and loop closing pays: ATE at most half of the same mode's run without loop
closing. Concurrent runs are not repeatable frame for frame, so only those outcomes are checked.
Two offline runs of the 548-frame corridor: ~5-8 minutes on 2 cores.
"""

from __future__ import annotations

import json

import pytest

from hetslam.eval import evaluate
from hetslam.sim import corridor_start_revisit, scenario_poses
from hetslam.system.run import run_dataset

pytestmark = pytest.mark.slow

SCENARIO = "corridor"


@pytest.fixture(scope="module")
def offline_runs(tmp_path_factory, rendered):
    root = tmp_path_factory.mktemp("loop-threads")
    seq = rendered(SCENARIO)  # the corridor test_loop_closing_sim.py rendered
    out = {}
    for name, closing in (("with", True), ("without", False)):
        summary = run_dataset(seq, root / name, mode="offline", progress=False, loop_closing=closing)
        result = evaluate(root / name / "trajectory.tum", seq / "groundtruth.txt")
        out[name] = (summary, result, root / name)
    return out


def test_the_loop_thread_closes_the_corridor_loop(offline_runs):
    summary, result, out = offline_runs["with"]
    loops = json.loads((out / "loops.json").read_text())
    assert len(loops) == 1 and summary.loops == 1, loops
    loop = loops[0]
    revisit = corridor_start_revisit(len(scenario_poses(SCENARIO)))
    assert revisit - 40 <= loop["frame_index"] <= revisit + 30, (loop, revisit)
    assert loop["loop_frame_index"] <= summary.first_ok + 15, loop
    assert loop["sim3_inliers"] >= 20 and loop["matches"] >= 40
    assert loop["global_ba"], "the global BA thread's result was not merged"


def test_threaded_loop_closing_cuts_the_ate_below_half(offline_runs):
    # The sync run (test_loop_closing_sim.py) holds the tighter bounds. With the threads
    # the correction's timing against the run's end varies with the machine's load: a CI dry run on the
    # loaded 2-core box gave 0.70 against 1.96 cm (2.8x), other runs passed a third.
    _, with_lc, _ = offline_runs["with"]
    _, without, _ = offline_runs["without"]
    assert with_lc["ate_rmse_m"] <= without["ate_rmse_m"] / 2, (with_lc["ate_rmse_m"], without["ate_rmse_m"])


def test_threaded_loop_closing_timing_rows_are_recorded(offline_runs):
    _, _, out = offline_runs["with"]
    report = json.loads((out / "timing.json").read_text())
    lc = report["loop_closing"]
    processed = report["local_mapping"]["local_mapping_total"]["count"]
    # every keyframe local mapping kept was checked by the thread (culled ones may be skipped)
    assert lc["candidate_detection"]["count"] >= 0.8 * processed and lc["keyframe_bow"]["count"] >= 30
    assert lc["loop_correction"]["count"] == 1 and lc["global_ba"]["count"] == 1
    assert "| Loop Closing | Candidate Detection |" in (out / "timing.md").read_text()
