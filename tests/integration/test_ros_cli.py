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
