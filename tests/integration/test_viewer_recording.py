"""The rerun viewer end to end: `hetslam demo --rerun-save` read back with rerun's own reader
(rerun.chunk.RrdReader), the replay of a stored run (`hetslam view RUN --db`), and the one-line error
where the viewer extra is not installed."""

from __future__ import annotations

import csv
import logging
import os
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

pytest.importorskip("rerun", reason="rerun-sdk (the 'viewer' extra) is not installed")

from hetslam.cli import main  # noqa: E402
from hetslam.io import load_settings, open_dataset  # noqa: E402
from hetslam.io.trajectory import read_trajectory  # noqa: E402
from hetslam.sim import render_scenario  # noqa: E402
from hetslam.store import KeyframeRecord, PoseRecord, SqliteStore  # noqa: E402
from hetslam.system.slam import SlamSystem  # noqa: E402
from hetslam.viewer.readback import last_array, read_columns  # noqa: E402

pytestmark = pytest.mark.slow
FRAMES = 60


def _ply_points(path: Path) -> np.ndarray:
    lines = path.read_text().splitlines()
    n = int(next(x for x in lines if x.startswith("element vertex")).split()[2])
    start = lines.index("end_header") + 1
    return np.array([[float(v) for v in ln.split()[:3]] for ln in lines[start:start + n]]).reshape(-1, 3)


def _sorted_rows(a: np.ndarray) -> np.ndarray:
    return a[np.lexsort(a.T[::-1])]


class _Drops(logging.Handler):
    """The viewer's end-of-run line: how many frame items it dropped (a slow viewer drops, by design)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.frames: int | None = None
        self.priority: str | None = None
        self.prepared: int | None = None

    def emit(self, record) -> None:
        m = re.search(r"viewer: dropped (\d+) frame.*\(priority (.+)\); (\d+) map updates prepared",
                      record.getMessage())
        if m:
            self.frames, self.priority, self.prepared = int(m.group(1)), m.group(2), int(m.group(3))


def _record_demo(out, frames: int, *extra: str) -> _Drops:
    drops = _Drops()
    logger = logging.getLogger("hetslam.viewer")
    level = logger.level
    logger.addHandler(drops)
    logger.setLevel(logging.INFO)
    try:
        assert main(["demo", "--out", str(out), "--frames", str(frames), "--rerun-save", str(out / "demo.rrd"),
                     *extra]) == 0
    finally:
        logger.removeHandler(drops)
        logger.setLevel(level)
    assert drops.frames is not None, "the viewer did not report its drops"
    return drops


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    # what a recording holds is checked here, so the viewer's process runs at normal priority: at the
    # default (idle) it gets only CPU time nothing else wants, and on a box the suite keeps busy it
    # drops most frames, by design (test_idle_viewer_keeps_the_final_map covers the default)
    out = tmp_path_factory.mktemp("viewer") / "demo"
    drops = _record_demo(out, FRAMES, "--viewer-priority", "normal")
    # the demo maps in a process of its own, which cuts its map updates down for the viewer
    assert drops.priority == "normal" and drops.prepared > 0
    rrd = out / "demo.rrd"
    return out, rrd, read_columns(rrd), drops.frames


def test_idle_viewer_keeps_the_final_map(tmp_path):
    """The default: the viewer's process at idle priority (SCHED_IDLE on Linux) may drop frames, but the
    run ends normally and the recording holds the final map, logged once the run is done."""
    out = tmp_path / "demo"
    drops = _record_demo(out, 30)
    expected = "idle" if hasattr(os, "SCHED_IDLE") else "nice 10"
    assert drops.priority == expected and 0 <= drops.frames <= 30
    rows = read_columns(out / "demo.rrd")
    ply = _ply_points(out / "map.ply")
    pts = last_array(rows["/world/map_points"], "Points3D:positions")
    np.testing.assert_allclose(_sorted_rows(pts), _sorted_rows(ply), atol=1e-4)


def test_demo_recording_holds_the_trajectory(demo):
    out, _, rows, dropped = demo
    with open(out / "states.csv") as f:
        states = list(csv.DictReader(f))
    # frames posed while tracked (the initial map's reference frame gets its pose only afterwards)
    tracked = [s for s in states if s["state"] == "OK" and s["reason"] != "first keyframe of the initial map"]
    strip = np.asarray(rows["/world/trajectory"][-1]["LineStrips3D:strips"][0])
    assert len(tracked) - dropped <= len(strip) <= len(tracked) and len(tracked) > FRAMES // 2
    assert len(rows["/world/camera"]) == len(strip)
    if dropped:  # which frames the viewer dropped is not recorded: compare the frames it kept
        kept = {r["frame"] for r in rows["/world/camera"]}
        tracked = [s for s in tracked if int(s["frame"]) in kept]
    # the centres as tracked are the written trajectory's (placed on the final keyframes) up to the
    # local BA's corrections: a T_cw logged as T_wc would be metres off
    stamps, T_wc = read_trajectory(out / "trajectory.tum")
    final = {round(t, 6): T[:3, 3] for t, T in zip(stamps, T_wc)}
    live = [strip[i] for i in range(len(tracked))]
    ref = np.array([final[round(float(s["timestamp"]), 6)] for s in tracked])
    path_len = np.linalg.norm(np.diff(ref, axis=0), axis=1).sum()
    assert np.abs(np.array(live) - ref).max() < 0.05 * path_len
    frames = [r["frame"] for r in rows["/tracking/state"]]
    assert len(frames) == FRAMES - dropped and set(frames) <= set(range(FRAMES)) and frames == sorted(frames)
    assert all(r.get("time") is not None for r in rows["/tracking/state"])
    assert len(rows["/timings_ms/tracking_total"]) == FRAMES - dropped


def test_demo_recording_holds_the_final_map_points(demo):
    out, _, rows, _ = demo
    pts = last_array(rows["/world/map_points"], "Points3D:positions")
    ply = _ply_points(out / "map.ply")
    assert pts.shape == ply.shape and len(ply) > 100
    np.testing.assert_allclose(_sorted_rows(pts), _sorted_rows(ply), atol=1e-4)  # float32 in rerun
    assert len(rows["/world/map_points"][-1]["Points3D:colors"]) == len(ply)
    assert len(last_array(rows["/world/keyframes"], "Points3D:positions")) >= 2
    assert len(rows["/world/graph/spanning_tree"][-1]["LineStrips3D:strips"]) >= 1


def test_demo_recording_holds_the_images_and_coloured_keypoints(demo):
    out, _, rows, dropped = demo
    image_rows = [r for r in rows["/world/camera/image"] if r.get("EncodedImage:blob") is not None]
    assert len(image_rows) == FRAMES - dropped and image_rows  # a busy box may make the viewer drop frames
    blob = bytes(np.asarray(image_rows[-1]["EncodedImage:blob"][0], np.uint8))
    img = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED)
    w, h = open_dataset(out / "sequence").image_size
    assert img.shape[:2] == (h, w)
    pin = [r for r in rows["/world/camera/image"] if r.get("Pinhole:resolution") is not None]
    assert np.allclose(pin[0]["Pinhole:resolution"][0], [w, h])
    kp = rows["/world/camera/image/keypoints"][-1]
    colours = {c for c in kp["Points2D:colors"]}
    green = (40 << 24) | (220 << 16) | (40 << 8) | 255  # "matched" of KEYPOINT_COLORS as rerun packs RGBA
    assert green in colours and len(kp["Points2D:positions"]) > 100


def _store_a_run(tmp: Path) -> tuple[Path, SqliteStore]:
    """A simulator run in this process, written to a store as the services' recorder writes one."""
    seq = render_scenario("nonplanar", tmp / "seq", seed=0, frames=40)
    ds = open_dataset(seq)
    cfg = load_settings(seq / "settings.yaml").with_image_size(*ds.image_size)
    system = SlamSystem(cfg, run="sim", mode="sync")
    for fr in ds:
        system.process(fr.index, fr.timestamp, fr.image)
    system.finish()
    db = tmp / "runs.db"
    store = SqliteStore(db)
    store.put_poses("sim", [PoseRecord(r.index, r.timestamp, None if r.T_cw_live is None else np.linalg.inv(r.T_cw_live),
                                       r.state, r.reason) for r in system.records])
    kfs = system.mapper.map.keyframes.values()
    store.put_keyframes("sim", [KeyframeRecord(k.id, k.frame_index, k.timestamp, np.linalg.inv(k.T_cw)) for k in kfs])
    ids, xyz = system.map_points()
    store.put_map_points("sim", ids, xyz)
    system.close()
    return db, store


def test_view_replays_a_stored_run(tmp_path):
    db, store = _store_a_run(tmp_path)
    rrd = tmp_path / "replay.rrd"
    assert main(["view", "sim", "--db", str(db), "--rerun-save", str(rrd)]) == 0
    rows = read_columns(rrd)
    posed = store.poses("sim")
    strip = np.asarray(rows["/world/trajectory"][-1]["LineStrips3D:strips"][0])
    np.testing.assert_allclose(strip, [p.T_wc[:3, 3] for p in posed], atol=1e-5)
    assert [r["frame"] for r in rows["/tracking/state"]] == [p.frame_index for p in store.poses("sim", posed_only=False)]
    _, xyz = store.map_points("sim")
    np.testing.assert_allclose(_sorted_rows(last_array(rows["/world/map_points"], "Points3D:positions")),
                               _sorted_rows(xyz), atol=1e-4)
    assert len(last_array(rows["/world/keyframes"], "Points3D:positions")) == len(store.keyframes("sim"))
    final = np.asarray(rows["/world/trajectory_final"][-1]["LineStrips3D:strips"][0])
    np.testing.assert_allclose(final, [p.T_wc[:3, 3] for p in store.trajectory("sim")], atol=1e-5)


def test_view_names_an_unknown_run_and_the_runs_there(tmp_path, capsys):
    db = tmp_path / "runs.db"
    s = SqliteStore(db)
    s.put_poses("present", [PoseRecord(0, 0.0, np.eye(4), "OK")])
    assert main(["view", "absent", "--db", str(db), "--rerun-save", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err
    assert "no run 'absent'" in err and "present" in err


def test_a_stopped_viewer_process_never_blocks_the_run_and_frames_are_dropped_first(tmp_path):
    """The viewer's process frozen (SIGSTOP): the pipe fills, then the queue; on_frame keeps returning."""
    import os
    import signal
    import threading

    from hetslam.system.observer import FrameView
    from hetslam.viewer.drop_queue import FRAME, MAP
    from hetslam.viewer.observer import ViewerProcess

    obs = ViewerProcess("stopped", save=str(tmp_path / "stopped.rrd"), capacity=8)
    os.kill(obs._proc.pid, signal.SIGSTOP)
    img = np.random.default_rng(0).integers(0, 255, (376, 1241), np.uint8)  # > a pipe's buffer each

    def run_frames() -> None:
        for i in range(200):
            obs.on_frame(FrameView(i, i / 10, "OK", "", np.eye(4), 10, -1, {}, img))

    t = threading.Thread(target=run_frames)
    t.start()
    t.join(60)
    stalled = t.is_alive()
    os.kill(obs._proc.pid, signal.SIGCONT)
    t.join(60)
    assert not stalled, "on_frame blocked while the viewer process was stopped"
    obs.close()
    dropped = obs.queue.dropped[FRAME]
    assert dropped >= 200 - 8 - 3 and obs.queue.dropped[MAP] == 0  # at most the queue and a few in flight got through
    assert obs.stats["frames_logged"] == 200 - dropped


HIDE_RERUN = """
import sys
class Hide:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "rerun":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Hide())
from hetslam.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("argv", [
    ["demo", "--out", "{tmp}/demo", "--rerun-save", "{tmp}/demo.rrd"],
    ["demo", "--out", "{tmp}/demo", "--view"],
    ["run", "{tmp}/nowhere", "--rerun-save", "{tmp}/r.rrd"],
    ["view", "somerun", "--db", "{tmp}/runs.db"],
])
def test_without_the_viewer_extra_the_command_says_what_to_install(tmp_path, argv):
    args = [a.format(tmp=tmp_path) for a in argv]
    p = subprocess.run([sys.executable, "-c", HIDE_RERUN, *args], capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if "hetslam: error" in ln]
    assert len(lines) == 1 and "pip install 'hetslam[viewer]'" in lines[0], p.stderr
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "demo").exists()  # it stopped before rendering or running anything
