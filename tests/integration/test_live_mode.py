"""`hetslam run --mode live`: real KITTI frames released at their timestamps; every frame gets one
outcome (tracked, lost, ... or DROPPED with its reason) and timing.json counts them. How many frames
a machine drops depends on its speed: the live benchmark (benchmarks/bench_realtime.py) reports that;
these tests check the bookkeeping, on a dataset played 20 times faster than its camera (200 fps), which
no tracker here keeps up with."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from hetslam.errors import HetslamError

pytestmark = pytest.mark.slow
FRAMES = 50


@pytest.fixture(scope="module")
def live_run(kitti07, tmp_path_factory):
    out = tmp_path_factory.mktemp("live")
    cmd = [sys.executable, "-m", "hetslam.cli", "run", str(kitti07), "--settings", "KITTI04-12", "--out", str(out),
           "--no-progress", "--mode", "live", "--speed", "20", "--max-frames", str(FRAMES)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out / "states.csv") as f:
        rows = list(csv.DictReader(f))
    return out, rows, json.loads((out / "timing.json").read_text())


def test_every_released_frame_has_one_outcome_in_order(live_run):
    _, rows, _ = live_run
    assert [int(r["frame"]) for r in rows] == list(range(FRAMES))
    assert any(r["state"] == "DROPPED" for r in rows) and rows[-1]["state"] != "DROPPED"  # the last is taken
    for r in rows:
        if r["state"] == "DROPPED":
            assert r["reason"].startswith("dropped: frame ") and int(r["tracked_points"]) == 0


def test_timing_counts_released_taken_and_dropped(live_run):
    _, rows, timing = live_run
    live = timing["live"]
    dropped = sum(r["state"] == "DROPPED" for r in rows)
    assert live == {"released": FRAMES, "taken": FRAMES - dropped, "dropped": dropped,
                    "tracked_ok": sum(r["state"] == "OK" for r in rows)}
    # only frames the tracker took have tracking times
    assert timing["tracking"]["tracking_total"]["count"] == FRAMES - dropped


def test_dropped_frames_are_not_in_the_trajectory(live_run):
    out, rows, _ = live_run
    stamps = {f"{float(line.split()[0]):.6f}" for line in (out / "trajectory.tum").read_text().splitlines()
              if line and not line.startswith("#")}
    dropped = {f"{float(r['timestamp']):.6f}" for r in rows if r["state"] == "DROPPED"}
    assert not stamps & dropped


def test_live_mode_through_the_services_is_the_realtime_feed():
    from argparse import Namespace

    from hetslam.system.cli import services_argv

    args = Namespace(dataset="d", settings="KITTI04-12", out="o", accel="auto", max_frames=None, mode="live", speed=1.0,
                     no_loop_closing=False, no_relocalization=False, vocabulary=None, eval=False, no_progress=True,
                     save_map=None, load_map=None, localize_only=False, stop_on_bad_frame=False)
    argv = services_argv(args)
    assert "--realtime" in argv and argv[argv.index("--rate") + 1] == "realtime"
    args.speed = 3.0
    with pytest.raises(HetslamError, match="--speed"):
        services_argv(args)


def test_speed_needs_live_mode(kitti07, tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hetslam.cli", "run", str(kitti07), "--settings", "KITTI04-12",
                           "--out", str(tmp_path), "--speed", "2"], capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0 and "--speed 2 paces live input: it needs --mode live" in proc.stderr


def _sync_states(kitti07, frames) -> dict[int, str]:
    """States of a sync run (repeatable frame for frame) fed only `frames`; the others are DROPPED as
    live input drops them."""
    from hetslam.io import load_settings, open_dataset
    from hetslam.system.run import resolve_settings
    from hetslam.system.slam import SlamSystem

    ds = open_dataset(kitti07)
    cfg = load_settings(resolve_settings(kitti07, "KITTI04-12")).with_image_size(*ds.image_size)
    system = SlamSystem(cfg, run="drop", mode="sync")
    states = {}
    try:
        for frame in ds:
            if frame.index > max(frames):
                break
            if frame.index not in frames:
                system.record_dropped(frame.index, frame.timestamp, "dropped by the test")
                continue
            states[frame.index] = system.process(frame.index, frame.timestamp, frame.image).state.value
        system.finish()
    finally:
        system.close()
    return states


def _tracked_after_initialization(states: dict[int, str], first: int) -> dict[int, str]:
    """The states after the initializing frame (the first OK after the run's first frame), which
    must come within 20 frames; returns those that are not OK."""
    first_ok = min(i for i, s in states.items() if s == "OK" and i > first)
    assert first_ok <= first + 20, states
    return {i: s for i, s in states.items() if i > first_ok and s != "OK"}


def test_a_dropped_frame_does_not_lose_the_track(kitti07):
    """Live input drops a frame when the tracker is late; the next frame is then two frame intervals
    on, and the motion model must predict over both (Tracker._track_motion_model). Frame 32 of the
    KITTI subset comes where the map holds few points (about 100 tracked): predicting one interval
    there lost the track for good at frame 33 (27 frames OK, in a live benchmark run and here in
    sync mode, which repeats it frame for frame); over the gap, every later frame tracks."""
    states = _sync_states(kitti07, set(range(60)) - {32})
    assert not _tracked_after_initialization(states, 0)


def test_a_run_that_starts_mid_sequence_tracks(kitti07):
    """A live run whose first frames were dropped (the services' tracker busy with its first frame)
    initialized at frame 26 from 24, small-baseline and turning, and the next frame's pose
    optimization, from 50 px off, came back unmoved with no inlier: map reset, again and again (80 of
    136 frames OK). The pose optimization now damps as g2o does (optimize/pose.py)."""
    states = _sync_states(kitti07, set(range(24, 60)))
    assert not _tracked_after_initialization(states, 24)
