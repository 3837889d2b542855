"""`hetslam run` on bad input: one clear error line naming the file, a nonzero exit, and nothing computed lost."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SETTINGS_OK = Path(__file__).resolve().parents[2] / "src" / "hetslam" / "settings" / "KITTI04-12.yaml"


def hetslam(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hetslam.cli", *args], capture_output=True, text=True, timeout=timeout)


def _error_line(proc: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("hetslam: error:")]
    assert len(lines) == 1, proc.stderr
    return lines[0]


def _tum_copy(src: Path, dst: Path, n: int) -> Path:
    (dst / "rgb").mkdir(parents=True)
    lines = [ln for ln in (src / "rgb.txt").read_text().splitlines() if ln and not ln.startswith("#")][:n]
    for ln in lines:
        shutil.copy(src / ln.split()[1], dst / ln.split()[1])
    (dst / "rgb.txt").write_text("\n".join(lines) + "\n")
    return dst


def test_unknown_layout(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    proc = hetslam("run", str(tmp_path), "--settings", str(SETTINGS_OK), "--out", str(tmp_path / "out"))
    assert proc.returncode != 0
    assert str(tmp_path) in _error_line(proc)


def test_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    proc = hetslam("run", str(tmp_path / "empty"), "--settings", str(SETTINGS_OK), "--out", str(tmp_path / "out"))
    assert proc.returncode != 0
    assert "empty" in _error_line(proc)


def test_unreadable_video(tmp_path):
    video = tmp_path / "broken.mp4"
    video.write_bytes(b"this is not a video")
    proc = hetslam("run", str(video), "--settings", str(SETTINGS_OK), "--out", str(tmp_path / "out"))
    assert proc.returncode != 0
    assert "broken.mp4" in _error_line(proc)


@pytest.mark.parametrize("edit, expect", [
    (lambda s: s.replace("Camera.fx: 707.0912\n", ""), "Camera.fx: missing"),
    (lambda s: s.replace("Camera.fx: 707.0912", "Camera.fx: abc"), "Camera.fx"),
])
def test_bad_settings(kitti07, tmp_path, edit, expect):
    bad = tmp_path / "settings.yaml"
    bad.write_text(edit(SETTINGS_OK.read_text()))
    proc = hetslam("run", str(kitti07), "--settings", str(bad), "--out", str(tmp_path / "out"))
    assert proc.returncode != 0
    line = _error_line(proc)
    assert "settings.yaml" in line and expect in line


def test_missing_settings_for_dataset_without_one(kitti07, tmp_path):
    proc = hetslam("run", str(kitti07), "--out", str(tmp_path / "out"))
    assert proc.returncode != 0
    assert "--settings" in _error_line(proc)


def test_bad_frame_in_the_middle_is_skipped_and_run_goes_on(kitti07, tmp_path):
    ds = _tum_copy(kitti07, tmp_path / "seq", 30)
    (ds / "rgb" / "000015.png").write_bytes(b"\x89PNG broken")
    proc = hetslam("run", str(ds), "--settings", "KITTI04-12", "--out", str(tmp_path / "out"), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "000015.png" in proc.stderr
    states = (tmp_path / "out" / "states.csv").read_text().splitlines()
    assert len(states) == 1 + 29
    assert len((tmp_path / "out" / "trajectory.tum").read_text().splitlines()) > 15


def test_bad_frame_stops_with_flag_and_keeps_trajectory(kitti07, tmp_path):
    ds = _tum_copy(kitti07, tmp_path / "seq", 30)
    (ds / "rgb" / "000020.png").unlink()
    proc = hetslam("run", str(ds), "--settings", "KITTI04-12", "--out", str(tmp_path / "out"), "--no-progress",
                   "--stop-on-bad-frame")
    assert proc.returncode != 0
    assert "000020.png" in proc.stdout + proc.stderr
    states = (tmp_path / "out" / "states.csv").read_text().splitlines()
    assert len(states) == 1 + 20
    traj = [ln for ln in (tmp_path / "out" / "trajectory.tum").read_text().splitlines() if not ln.startswith("#")]
    assert len(traj) > 5
