"""The command line's ROS flags where the ros extra (rosbags) is not installed, and with
`hetslam run --services`. A child interpreter hides rosbags (a meta-path finder that refuses it, as
an installation without it would), then runs the real command line."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from hetslam.system.cli import add_commands, services_argv

HIDE_ROSBAGS = """
import sys
class Hide:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "rosbags":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Hide())
from hetslam.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _without_rosbags(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", HIDE_ROSBAGS, *map(str, args)], capture_output=True, text=True,
                          timeout=300)


def test_bag_and_rosbag2_name_the_extra_in_one_line(kitti07, tmp_path):
    bag = tmp_path / "cam.mcap"
    bag.write_bytes(b"\x89MCAP0\r\n")  # detected by name; rosbags is never reached
    for argv, what in [
        (["run", bag, "--topic", "/camera/image_raw", "--settings", "KITTI04-12"], f"reading the ROS bag {bag}"),
        (["run", kitti07, "--settings", "KITTI04-12", "--rosbag2", tmp_path / "out_bag"], "--rosbag2"),
    ]:
        proc = _without_rosbags(*argv, "--out", tmp_path / "out", "--no-progress", "--max-frames", "2")
        assert proc.returncode == 2, proc.stderr
        lines = [ln for ln in proc.stderr.strip().splitlines() if "WARNING" not in ln]
        assert lines == [f"hetslam: error: {what} needs the ros extra (rosbags not installed): "
                         "pip install 'hetslam[ros]'"], proc.stderr
    assert not (tmp_path / "out" / "trajectory.tum").exists()  # refused before the run, not after it


def _run_args(*argv):
    p = argparse.ArgumentParser()
    add_commands(p.add_subparsers(dest="command"))
    return p.parse_args(["run", *argv])


def test_run_services_takes_the_topic_and_refuses_rosbag2(kitti07):
    argv = services_argv(_run_args(str(kitti07), "--settings", "KITTI04-12", "--services", "--topic", "/cam"))
    assert argv[argv.index("--topic") + 1] == "/cam"
    with pytest.raises(Exception, match=r"--rosbag2 \(fetch GET /runs/\{run\}/trajectory\?format=rosbag2"):
        services_argv(_run_args(str(kitti07), "--settings", "KITTI04-12", "--services", "--rosbag2", "x"))


def test_feed_takes_a_source_or_ros2_in_and_services_need_the_camera_in_settings(tmp_path, capsys):
    from hetslam.cli import main

    pytest.importorskip("zenoh", reason="eclipse-zenoh (the 'services' extra) is not installed")
    for argv in (["feed"], ["feed", "somewhere", "--ros2-in", "/camera/image_raw"]):
        proc = subprocess.run([sys.executable, "-m", "hetslam.cli", *argv], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [
            "hetslam: error: hetslam feed: give a SOURCE or --ros2-in TOPIC (one of them)"], proc.stderr
    orb_only = tmp_path / "orb_only.yaml"
    orb_only.write_text("%YAML:1.0\nORBextractor.nFeatures: 1000\nORBextractor.scaleFactor: 1.2\n"
                        "ORBextractor.nLevels: 8\nORBextractor.iniThFAST: 20\nORBextractor.minThFAST: 7\n")
    assert main(["run-services", str(tmp_path), "--topic", "/cam", "--settings", str(orb_only)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the services take the camera from --settings only" in err[0], err
    assert f"{orb_only}: Camera.fx: missing" in err[0]
