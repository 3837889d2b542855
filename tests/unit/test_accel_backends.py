"""Every device backend agrees with the numpy reference (same sample sets), devices are listed with
capabilities, the FPGA binary-loading path works, and the CLI prints the contract's fields."""

import json
import warnings

import numpy as np
import pytest
from accel_helpers import DEVICE_BACKENDS, assert_same_ransac
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hetslam.accel import (
    AccelJobError, DeviceCapabilities, NormalizeJob, RansacJob, backend_unavailable_reason, fpga_backend, list_devices,
    run_job, sample_sets,
)  # fmt: skip
from hetslam.accel.scenes import two_view_scene

needs_opencl = pytest.mark.needs_backend("opencl")
warnings.filterwarnings("ignore", message="Non-empty compiler output")


def _both_or_error(job, backend):
    try:
        ref = run_job(job, backend="numpy")
    except AccelJobError as exc:  # every hypothesis degenerate: the device must say so too
        with pytest.raises(AccelJobError, match="degenerate"):
            run_job(job, backend=backend)
        return None, None, str(exc)
    return ref, run_job(job, backend=backend), None


@pytest.mark.parametrize("backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("planar,outliers,noise", [(0.0, 0.0, 1.0), (1.0, 0.2, 0.5), (0.95, 0.5, 1.0), (0.0, 0.3, 1.0)])
def test_backend_matches_reference_on_scenes(backend, planar, outliers, noise):
    x1, x2, _ = two_view_scene(2000, planar=planar, outliers=outliers, noise_px=noise, seed=11)
    job = RansacJob(x1, x2, iterations=200, sigma=1.0, seed=3)
    ref, got, _ = _both_or_error(job, backend)
    assert_same_ransac(ref, got, 2000)
    assert got.backend == backend and got.kernel_ms is not None and got.kernel_ms > 0


@pytest.mark.parametrize("backend", DEVICE_BACKENDS)
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    n=st.sampled_from([8, 9, 13, 64, 500, 4096]),
    planar=st.floats(0.0, 1.0),
    outliers=st.floats(0.0, 0.5),
    sigma=st.sampled_from([0.5, 1.0, 2.0]),
    seed=st.integers(0, 2**31 - 1),
)
def test_property_backend_matches_reference(backend, n, planar, outliers, sigma, seed):
    x1, x2, _ = two_view_scene(n, planar=planar, outliers=outliers, noise_px=1.0, seed=seed % 1000)
    iterations = 30 if n > 1000 else 60
    job = RansacJob(x1, x2, iterations=iterations, sigma=sigma, sample_sets=sample_sets(n, iterations, seed))
    ref, got, err = _both_or_error(job, backend)
    if err is None:
        assert_same_ransac(ref, got, n)


@pytest.mark.parametrize("backend", DEVICE_BACKENDS)
@pytest.mark.parametrize("n1,n2", [(2048, 2048), (1024, None), (2, 4096), (4096, 3)])
def test_normalize_matches_reference(backend, n1, n2):
    rng = np.random.default_rng(n1)
    p1 = rng.uniform(0, 1241, (n1, 2))
    p2 = None if n2 is None else rng.uniform(0, 376, (n2, 2))
    ref = run_job(NormalizeJob(p1, p2))
    got = run_job(NormalizeJob(p1, p2), backend=backend)
    np.testing.assert_allclose(got.points1n, ref.points1n, rtol=1e-5, atol=1e-5)  # float32, as the paper
    np.testing.assert_allclose(got.T1, ref.T1, rtol=1e-5, atol=1e-4)
    if n2 is None:
        assert got.points2n is None and got.T2 is None
    else:
        np.testing.assert_allclose(got.points2n, ref.points2n, rtol=1e-5, atol=1e-5)


def test_list_devices_and_capabilities_round_trip():
    devs = list_devices()
    assert devs[0].backend == "numpy"
    for d in devs:
        assert d.type in ("cpu", "gpu", "fpga") and "normalize" in d.jobs
        again = DeviceCapabilities.from_dict(json.loads(json.dumps(d.to_dict())))
        assert again == d
    backends = {d.backend for d in devs}
    for b in ("opencl", "fpga", "cuda"):
        assert (b in backends) == (backend_unavailable_reason(b) is None)


@needs_opencl
def test_device_setup_is_cached_once_per_process():
    from hetslam.accel import opencl_backend

    assert opencl_backend.get_runner() is opencl_backend.get_runner()


@pytest.mark.needs_backend("fpga")  # emulated: the FPGA variant built on a CPU OpenCL device
def test_fpga_backend_loads_an_offline_program_binary(tmp_path):
    binary = fpga_backend.build_emulator_binary(tmp_path / "hetslam_accel.aocx")
    assert binary.stat().st_size > 0
    try:
        fpga_backend.configure(binary=binary, emulate=True)
        runner = fpga_backend.get_runner()
        assert runner.binary == binary.read_bytes()
        assert runner.caps.kernel_variant == "fpga-emulated"
        x1, x2, _ = two_view_scene(300, planar=0.5, outliers=0.2, seed=2)
        job = RansacJob(x1, x2, iterations=50, seed=4)
        assert_same_ransac(run_job(job), run_job(job, backend="fpga"), 300)
        bad = tmp_path / "empty.aocx"
        bad.write_bytes(b"")
        fpga_backend.configure(binary=bad, emulate=True)
        with pytest.raises(AccelJobError, match="empty"):
            run_job(job, backend="fpga")
        fpga_backend.configure(binary=tmp_path / "missing.aocx", emulate=True)
        with pytest.raises(AccelJobError, match="does not exist"):
            run_job(job, backend="fpga")
    finally:
        fpga_backend.configure(emulate=True)


def test_fpga_backend_without_device_or_emulation_says_why():
    try:
        fpga_backend.configure(emulate=False)
        if fpga_backend.devices():
            pytest.skip("a real FPGA is present")
        assert "ACCELERATOR" in backend_unavailable_reason("fpga")
        with pytest.raises(AccelJobError, match="ACCELERATOR"):
            run_job(NormalizeJob(np.arange(8.0).reshape(4, 2) ** 2, None), backend="fpga")
    finally:
        fpga_backend.configure(emulate=True)


CUDA_WHY = backend_unavailable_reason("cuda")


@pytest.mark.gpu
@pytest.mark.needs_backend("cuda")
def test_cuda_matches_reference():
    x1, x2, _ = two_view_scene(2000, planar=0.3, outliers=0.2, seed=1)
    job = RansacJob(x1, x2, iterations=200, seed=0)
    assert_same_ransac(run_job(job), run_job(job, backend="cuda"), 2000)
    p = np.random.default_rng(0).uniform(0, 640, (2048, 2))
    np.testing.assert_allclose(run_job(NormalizeJob(p, p), backend="cuda").points1n, run_job(NormalizeJob(p, p)).points1n, atol=1e-5)


def test_cuda_unavailable_is_an_error_naming_the_reason():
    if CUDA_WHY is None:
        pytest.skip("an NVIDIA GPU is present")
    with pytest.raises(AccelJobError, match="cuda backend"):
        run_job(NormalizeJob(np.arange(8.0).reshape(4, 2) ** 2, None), backend="cuda")


def _cli(argv, capsys):
    import argparse

    from hetslam.accel import cli

    p = argparse.ArgumentParser(prog="hetslam")
    cli.add_commands(p.add_subparsers(dest="command"))
    args = p.parse_args(argv)
    rc = args.func(args)
    return rc, capsys.readouterr().out


def test_cli_ransac_normalize_devices(tmp_path, capsys):
    x1, x2, _ = two_view_scene(120, outliers=0.1, seed=6)
    m = tmp_path / "matches.txt"
    np.savetxt(m, np.hstack([x1, x2]))
    sets = sample_sets(120, 10, seed=2)
    s = tmp_path / "sets.txt"
    np.savetxt(s, sets, fmt="%d")
    rc, out = _cli(["accel", "ransac", str(m), "--sets", str(s), "--json"], capsys)
    d = json.loads(out)
    ref = run_job(RansacJob(x1, x2, iterations=10, sample_sets=sets))
    assert rc == 0 and d["model"] == ref.model and d["best_iter_h"] == ref.best_iter_h
    assert d["inliers_f"] == ref.inliers_f.astype(int).tolist() and len(d["scores_h"]) == 10
    p1 = tmp_path / "p1.txt"
    np.savetxt(p1, x1)
    rc, out = _cli(["accel", "normalize", str(p1), str(p1), "--json"], capsys)
    assert rc == 0 and np.allclose(json.loads(out)["T1"], run_job(NormalizeJob(x1, x1)).T1)
    rc, out = _cli(["accel", "devices", "--json"], capsys)
    assert rc == 0 and json.loads(out)["devices"][0]["backend"] == "numpy"
    with pytest.raises(AccelJobError, match="expected 4"):
        _cli(["accel", "ransac", str(p1)], capsys)


@pytest.mark.parametrize("backend", DEVICE_BACKENDS)
def test_sample_sets_in_any_memory_order_reach_the_device_as_given(backend):
    x1, x2, _ = two_view_scene(300, planar=0.0, outliers=0.2, noise_px=1.0, seed=4)
    sets = sample_sets(300, 40, seed=5)
    ref = run_job(RansacJob(x1, x2, iterations=40, sample_sets=sets), backend="numpy")
    got = run_job(RansacJob(x1, x2, iterations=40, sample_sets=np.asfortranarray(sets)), backend=backend)
    assert_same_ransac(ref, got, 300)


@pytest.mark.parametrize("backend", DEVICE_BACKENDS)
def test_consecutive_jobs_differing_in_one_argument_get_their_own_answers(backend):
    """The runner re-sets a kernel's arguments only when they change: jobs that differ only in
    sigma, only in the sample sets, or only in the points (same sizes, same buffers) must each
    get the reference's answer, and so must the first job again."""
    x1, x2, _ = two_view_scene(400, planar=0.5, outliers=0.2, noise_px=1.0, seed=9)
    y1, y2, _ = two_view_scene(400, planar=0.0, outliers=0.3, noise_px=1.0, seed=10)
    jobs = [
        RansacJob(x1, x2, iterations=40, sigma=1.0, seed=1),
        RansacJob(x1, x2, iterations=40, sigma=2.0, seed=1),
        RansacJob(x1, x2, iterations=40, sigma=2.0, seed=2),
        RansacJob(y1, y2, iterations=40, sigma=2.0, seed=2),
        RansacJob(x1, x2, iterations=40, sigma=1.0, seed=1),
    ]
    for job in jobs:
        assert_same_ransac(run_job(job), run_job(job, backend=backend), 400)


@needs_opencl
def test_zero_copy_and_upload_paths_give_the_same_answers():
    """On a CPU device that computes in host memory (PoCL) a job's input is written straight into a
    USE_HOST_PTR buffer; elsewhere it is uploaded. Both paths, on the same device, give bitwise the
    same results, for jobs that grow the input array and shrink again (new points every job)."""
    from hetslam.accel import opencl_backend
    from hetslam.accel.opencl_runtime import DeviceRunner

    fast = opencl_backend.get_runner()
    if not fast.zero_copy:
        pytest.skip(f"{fast.caps.name} does not read host memory in place: only the upload path runs here")
    upload = DeviceRunner(fast.device, fast.caps)
    upload.zero_copy = False
    for k, n in enumerate((300, 5000, 300, 2000)):
        x1, x2, _ = two_view_scene(n, planar=0.3 * k, outliers=0.2, noise_px=1.0, seed=20 + k)
        job = RansacJob(x1, x2, iterations=60, sigma=1.0, seed=k)
        a, b = upload.ransac(job), fast.ransac(job)
        assert (a.model, a.best_iter_h, a.best_iter_f) == (b.model, b.best_iter_h, b.best_iter_f)
        for name in ("scores_h", "scores_f", "counts_h", "counts_f", "inliers_h", "inliers_f", "H21", "F21"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"{name}, job {k}")
        assert_same_ransac(run_job(job), b, n)


@needs_opencl
def test_lane_and_scalar_hypotheses_kernels_choose_alike():
    """On CPUs the hypotheses run hyp_lanes iterations per work-item (ransac_lanes.cl); the scalar
    kernel (GPUs, FPGA) on the same device gives the same choices and scores, iteration counts
    that are and are not multiples of the lanes, seeded and explicit (repeated) sets."""
    from hetslam.accel import opencl_backend
    from hetslam.accel.opencl_runtime import DeviceRunner

    lanes = opencl_backend.get_runner()
    if lanes.hyp_lanes == 1:
        pytest.skip(f"{lanes.caps.name} has no double SIMD lanes: only the scalar kernel runs here")
    scalar = DeviceRunner(lanes.device, lanes.caps, hyp_lanes=1)
    x1, x2, _ = two_view_scene(800, planar=0.6, outliers=0.3, noise_px=1.0, seed=31)
    sets = sample_sets(800, 21, seed=3)
    sets[5] = sets[2]
    jobs = [RansacJob(x1, x2, iterations=it, sigma=1.0, seed=it) for it in (1, 8, 13, 200)]
    jobs.append(RansacJob(x1, x2, iterations=21, sample_sets=sets))
    for job in jobs:
        a, b = scalar.ransac(job), lanes.ransac(job)
        assert (a.model, a.best_iter_h, a.best_iter_f) == (b.model, b.best_iter_h, b.best_iter_f)
        for name in ("scores_h", "scores_f"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-9, atol=1e-9)
        for name in ("counts_h", "counts_f", "inliers_h", "inliers_f"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        assert_same_ransac(run_job(job), b, 800)
