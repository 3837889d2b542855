"""Relocalization on the simulator's kidnap scenario (a jump at frame 144 back to frame 20's pose),
then the saved map loaded again for --localize-only on the same sequence, and the CLI's errors for
bad map and vocabulary files. Shares one mapping run per module.

Frame 143, the one before the jump, is black (the lens covered while the camera is carried off): the
pose optimization, damping as g2o does, tracks the jump frame itself at the right pose from its
reference keyframe's matches (at frame 20's estimated position), so without the covered frame the
jump no longer needs relocalization; with it the tracker is LOST at 143 and must relocalize."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from tum_folders import COVERED, tum_subset

from hetslam.eval import evaluate
from hetslam.io import read_trajectory
from hetslam.sim.scenarios import kidnap_frames
from hetslam.system.run import run_dataset

pytestmark = pytest.mark.slow

JUMP, BACK = kidnap_frames(240)


def _states(out):
    with open(out / "states.csv") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def kidnap(tmp_path_factory, rendered):
    root = tmp_path_factory.mktemp("kidnap")
    seq = tum_subset(rendered("kidnap"), root / "seq", list(range(JUMP - 1)) + [COVERED] + list(range(JUMP, 240)))
    summary = run_dataset(seq, root / "map", mode="sync", progress=False, save_map=root / "kidnap.hsmap")
    return seq, root, summary


@pytest.fixture(scope="module")
def localized(kidnap):
    seq, root, _ = kidnap
    summary = run_dataset(seq, root / "loc", mode="sync", progress=False, load_map=root / "kidnap.hsmap",
                          localize_only=True)
    return summary


def test_lost_after_the_jump_then_relocalized_on_the_same_map(kidnap):
    seq, root, summary = kidnap
    assert (JUMP, BACK) == (144, 20)
    rows = _states(root / "map")
    state = {int(r["frame"]): r["state"] for r in rows}
    assert all(state[i] == "OK" for i in range(30, JUMP - 1)), "the core must track the sweep before the jump"
    assert state[JUMP - 1] == "LOST"  # the covered frame
    back = next(i for i in range(JUMP - 1, len(rows)) if state[i] == "OK")
    assert back - JUMP <= 10, f"relocalized only at frame {back}"
    # no new map: nothing initializes again, the keyframes of the first part are still in the map
    assert not [r for r in rows if int(r["frame"]) > JUMP and r["state"] in ("NOT_INITIALIZED", "INITIALIZING")]
    assert not [r for r in rows if "map reset" in r["reason"]]
    kf_stamps, _ = read_trajectory(root / "map" / "keyframes.tum")
    assert kf_stamps.min() < BACK / 30.0 + 0.5
    attempts = json.loads((root / "map" / "relocalization.json").read_text())
    assert attempts[-1]["ok"] and attempts[-1]["frame_index"] == back and attempts[-1]["inliers"] >= 50
    # relocalization recall over the frames after the jump (all retrace the mapped part of the sweep)
    after = [state[i] == "OK" for i in range(JUMP, len(rows))]
    recall = sum(after) / len(after)
    assert recall >= 0.9, recall
    result = evaluate(root / "map" / "trajectory.tum", seq / "groundtruth.txt")
    assert result["matched_poses"] >= 220 and result["ate_percent"] <= 1.0, result


def test_localize_only_on_the_saved_map_matches_the_mapping_run(kidnap, localized):
    seq, root, mapping = kidnap
    assert localized.keyframes == mapping.keyframes  # no new keyframes
    assert localized.map_points == mapping.map_points
    rows = _states(root / "loc")
    assert rows[0]["state"] == "OK"  # relocalized on the loaded map at once
    t_map, T_map = read_trajectory(root / "map" / "trajectory.tum")
    t_loc, T_loc = read_trajectory(root / "loc" / "trajectory.tum")
    loc_at = {round(t, 6): i for i, t in enumerate(t_loc)}
    common = [(i, loc_at[round(t, 6)]) for i, t in enumerate(t_map) if round(t, 6) in loc_at]
    assert len(common) >= 220
    # the loaded map fixes the frame: compare directly, in metres through the mapping run's Sim(3) scale
    scale = evaluate(root / "map" / "trajectory.tum", seq / "groundtruth.txt")["scale"]
    d = np.array([np.linalg.norm(T_map[i][:3, 3] - T_loc[j][:3, 3]) for i, j in common]) * scale
    assert d.max() < 0.01, f"max {d.max() * 100:.2f} cm"
    kf_map, _ = read_trajectory(root / "map" / "keyframes.tum")
    kf_loc, _ = read_trajectory(root / "loc" / "keyframes.tum")
    np.testing.assert_array_equal(kf_map, kf_loc)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "hetslam.cli", "run", *map(str, args), "--no-progress",
                           "--max-frames", "3"], capture_output=True, text=True, timeout=300)


def test_bad_map_and_vocabulary_files_are_clear_errors(kidnap, tmp_path):
    seq, root, _ = kidnap
    good = (root / "kidnap.hsmap").read_bytes()
    cases = {
        "truncated.hsmap": (good[: len(good) // 3], "truncated map file"),
        "corrupt.hsmap": (good[:5000] + bytes([good[5000] ^ 0x55]) + good[5001:], "CRC-32 mismatch"),
        "wrongversion.hsmap": (good[:8] + (99).to_bytes(4, "little") + good[12:], "format version 99"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / name
        path.write_bytes(content)
        proc = _cli(seq, "--out", tmp_path / "o", "--load-map", path, "--localize-only")
        assert proc.returncode == 2 and str(path) in proc.stderr and message in proc.stderr, (name, proc.stderr[-500:])
    vocab = tmp_path / "bad.hsv"
    vocab.write_bytes(b"HSVOCAB\0" + b"\x01" * 20)
    proc = _cli(seq, "--out", tmp_path / "o", "--vocabulary", vocab)
    assert proc.returncode == 2 and str(vocab) in proc.stderr and "truncated" in proc.stderr, proc.stderr[-500:]
    proc = _cli(seq, "--out", tmp_path / "o", "--localize-only")
    assert proc.returncode == 2 and "--load-map" in proc.stderr
    assert (root / "kidnap.hsmap").read_bytes() == good
