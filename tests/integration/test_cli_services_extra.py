"""The command line where the services extra is not installed, and `hetslam run --services`'s flags.

A child interpreter hides the services extra's modules (a meta-path finder that refuses them, as an
installation without them would), then runs the real command line."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

from hetslam.system.cli import add_commands, services_argv
from hetslam.system.components import DEFAULTS

HIDE_EXTRA = """
import sys
HIDDEN = ("zenoh", "google", "fastapi", "uvicorn", "pydantic_settings")
class Hide:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in HIDDEN:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, Hide())
from hetslam.cli import main
sys.exit(main(sys.argv[1:]))
"""


def without_extra(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", HIDE_EXTRA, *args], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("argv, command", [
    (["up"], "hetslam up"),
    (["feed", "somewhere"], "hetslam feed"),
    (["run-services", "somewhere"], "hetslam run-services"),
])
def test_service_commands_name_the_extra_in_one_line(argv, command):
    proc = without_extra(*argv)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"hetslam: error: {command} needs the services extra")
    assert "eclipse-zenoh" in lines[0] and "pip install 'hetslam[services]'" in lines[0]


def test_run_services_flag_names_the_extra(kitti07):
    proc = without_extra("run", str(kitti07), "--services", "--settings", "KITTI04-12")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip() == proc.stderr.strip().splitlines()[0]
    assert "hetslam run --services needs the services extra" in proc.stderr


def test_in_process_run_needs_no_extra(tmp_path):
    """`hetslam run` gets to the dataset (its own error), not to an ImportError of the transport layer."""
    (tmp_path / "empty").mkdir()
    proc = without_extra("run", str(tmp_path / "empty"), "--settings", "KITTI04-12", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert "services extra" not in proc.stderr and "empty" in proc.stderr


def _run_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers())
    return parser.parse_args(["run", *argv])


def test_run_services_forwards_the_flags_that_apply(kitti07, tmp_path):
    vocab = tmp_path / "v.hsv"
    argv = services_argv(_run_args(str(kitti07), "--services", "--settings", "KITTI04-12", "--out", "res",
                                   "--max-frames", "40", "--mode", "realtime", "--accel", "numpy", "--eval",
                                   "--no-loop-closing", "--no-relocalization", "--vocabulary", str(vocab),
                                   "--no-progress"))
    assert argv[:2] == ["run-services", str(kitti07)]
    pairs = {argv[i]: argv[i + 1] for i in range(2, len(argv) - 1) if argv[i].startswith("--")}
    assert Path(pairs["--settings"]).name == "KITTI04-12.yaml" and Path(pairs["--settings"]).is_absolute()
    assert (pairs["--out"], pairs["--max-frames"], pairs["--accel"]) == ("res", "40", "numpy")
    assert pairs["--vocabulary"] == str(vocab.resolve())
    for flag in ("--realtime", "--eval", "--no-loop-closing", "--no-relocalization", "--no-progress"):
        assert flag in argv
    # what run-services parses from it is what the run asked for
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    from hetslam.services.cli import add_commands as add_service_commands

    add_service_commands(sub)
    got = parser.parse_args(argv)
    assert (got.out, got.max_frames, got.accel, got.realtime, got.eval) == ("res", 40, "numpy", True, True)
    assert got.invoked_as == "hetslam run --services"


def test_run_services_defaults_to_the_datasets_own_settings(tmp_path):
    (tmp_path / "settings.yaml").write_text("%YAML:1.0\n")
    argv = services_argv(_run_args(str(tmp_path), "--services"))
    assert argv[argv.index("--settings") + 1] == str((tmp_path / "settings.yaml").resolve())
    assert "--realtime" not in argv  # offline: the tracker waits for the mapper, as in-process


@pytest.mark.parametrize("flags, named", [
    (["--save-map", "m.hsmap"], "--save-map"),
    (["--load-map", "m.hsmap"], "--load-map"),
    (["--load-map", "m.hsmap", "--localize-only"], "--localize-only"),
    (["--stop-on-bad-frame"], "--stop-on-bad-frame"),
    (["--mode", "sync"], "--mode sync"),
    (["--ba-solver", "schur" if DEFAULTS.ba_solver == "gtsam" else "gtsam"], "--ba-solver"),
])
def test_run_services_refuses_what_the_services_cannot_do_by_name(tmp_path, flags, named):
    from hetslam.errors import HetslamError

    with pytest.raises(HetslamError, match=f"not available on the services: .*{named} \\("):
        services_argv(_run_args(str(tmp_path), "--services", *flags))
