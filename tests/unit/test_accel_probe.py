"""OpenCL discovery probes each device in a child process: a device that cannot build and run a
tiny kernel is dropped with the reason and advice, a PoCL that aborts the process when it cannot
link is survived, verdicts are cached on disk by device and environment."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hetslam.accel import opencl_probe
from hetslam.accel.opencl_probe import ADVICE_CPU, ADVICE_LINK, advice_for, probe_keys, short_error

# The drivers' own words, as PoCL printed them on the development machine (pyopencl's bundled
# PoCL 3.0 on a Zen 5 CPU; Debian's PoCL 3.1 without ld on PATH, from stderr before its abort()).
BUNDLED_POCL_ON_ZEN5 = (
    "RuntimeError: clBuildProgram failed: BUILD_PROGRAM_FAILURE - clBuildProgram failed: BUILD_PROGRAM_FAILURE\n\n"
    "Build on <pyopencl.Device 'pthread-AMD EPYC' on 'Portable Computing Language' at 0x5575f4522c60>:\n\n"
    "error: unknown target CPU 'generic'\nDevice pthread-AMD EPYC failed to build the program\n\n(options: -I /x/pyopencl/cl)"
)
POCL_WITHOUT_LD = (
    'error: unable to execute command: Executable "ld" doesn\'t exist!\n'
    "error: linker command failed with exit code 1 (use -v to see invocation)\nFinal linking of kernel probe failed.\n"
)


def test_known_errors_map_to_advice():
    assert advice_for(BUNDLED_POCL_ON_ZEN5) == ADVICE_CPU
    assert advice_for(POCL_WITHOUT_LD) == ADVICE_LINK
    assert advice_for("/usr/bin/ld: cannot find -lgcc: No such file or directory") == ADVICE_LINK
    assert advice_for("did not finish within 30 s") == "its driver hangs on a tiny kernel"
    assert advice_for("something new") == "it cannot build and run a tiny kernel"
    assert short_error(BUNDLED_POCL_ON_ZEN5) == "error: unknown target CPU 'generic'"
    assert short_error("x" * 500).endswith("...") and len(short_error("x" * 500)) == 300


def test_a_device_the_child_does_not_list_is_unusable_with_the_reason():
    key = ("no such platform", "0", "no such device", "0", "0")
    v = probe_keys([key])[key]
    assert not v.usable and "did not list this device" in v.error


def test_a_probe_that_runs_past_its_time_is_killed_and_says_so():
    key = ("no such platform", "0", "no such device", "0", "0")
    v = probe_keys([key], timeout_s=0.001)[key]
    assert not v.usable and "did not finish within" in v.error


def _devices_json(tmp_path, extra_env, *args):
    env = dict(os.environ, HETSLAM_CACHE=str(tmp_path / "cache"), **extra_env)
    proc = subprocess.run([sys.executable, "-m", "hetslam.cli", "accel", "devices", "--json", *args],
                          capture_output=True, text=True, env=env, timeout=300)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def _pocl(devs):
    return [d for d in devs if d["platform"] == "Portable Computing Language"]


@pytest.mark.needs_backend("opencl")
def test_a_pocl_that_cannot_link_is_dropped_not_fatal(tmp_path):
    """Without ld on PATH, PoCL calls abort() at the first launch: the probe child dies, the
    command goes on and lists every PoCL device that works normally as unusable, with the advice."""
    working = _pocl(_devices_json(tmp_path, {})["devices"])
    if not working:
        pytest.skip("no working PoCL device here (the linker is PoCL's)")
    bin_dir = tmp_path / "bin"  # PATH with a python and no ld; PoCL's own kernel cache empty
    bin_dir.mkdir()
    (bin_dir / "python").symlink_to(sys.executable)
    out = _devices_json(tmp_path, {"PATH": str(bin_dir), "POCL_CACHE_DIR": str(tmp_path / "pocl")}, "--reprobe")
    assert not _pocl(out["devices"])
    bad = {u["name"]: u for u in out["unusable"]}
    for d in working:
        assert bad[d["name"]]["advice"] == ADVICE_LINK, bad[d["name"]]
        assert "SIGABRT" in bad[d["name"]]["error"] or "ld" in bad[d["name"]]["error"]


@pytest.mark.needs_backend("opencl")
def test_verdicts_are_cached_on_disk_by_device_and_reprobed_on_request(tmp_path):
    first = _devices_json(tmp_path, {})
    name = next(d["name"] for d in first["devices"] if d["backend"] == "opencl")
    cache = tmp_path / "cache" / opencl_probe.CACHE_FILE
    data = json.loads(cache.read_text())
    entry = next(e for e in data.values() if e["device"][2] == name and e["usable"])
    entry.update(usable=False, error="written into the cache by the test", advice="cached advice")
    cache.write_text(json.dumps(data))
    second = _devices_json(tmp_path, {})  # a new process takes the cached verdict: no probe
    assert name not in [d["name"] for d in second["devices"] if d["backend"] == "opencl"]
    assert {"name": name, "error": "written into the cache by the test"}.items() <= next(
        u for u in second["unusable"] if u["name"] == name).items()  # fmt: skip
    third = _devices_json(tmp_path, {}, "--reprobe")
    assert name in [d["name"] for d in third["devices"] if d["backend"] == "opencl"]
    assert Path(cache).is_file()
