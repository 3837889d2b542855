"""orb_extract on the device backends against the numpy reference, on real KITTI frames and on
simulator frames: at least 99.5 % of the reference's keypoints with identical position, octave and
angle, and bitwise-equal descriptors for identical keypoints (the issue's result contract)."""

import cv2
import numpy as np
import pytest
from _features_synth import texture

from hetslam.accel import OrbJob, backend_unavailable_reason, list_devices, run_job
from hetslam.accel.orb_pattern import check_model, cv2_blur, orb_pattern

# backends with a device here that serves orb_extract; the others are skipped with their reason
ORB_BACKENDS = []
for _b in ("opencl", "cuda"):
    _why = backend_unavailable_reason(_b)
    if _why is None and not any("orb_extract" in d.jobs for d in list_devices((_b,))):
        _why = "no device of this backend serves orb_extract"
    ORB_BACKENDS.append(pytest.param(_b, marks=pytest.mark.skipif(_why is not None, reason=f"{_b}: {_why}")))


def assert_orb_contract(ref, got, min_identical=0.995):
    """The result contract; returns the fraction of reference keypoints found identically."""
    assert got.backend != "numpy"
    key = lambda r: list(zip(r.octave.tolist(), r.uv[:, 0].tolist(), r.uv[:, 1].tolist()))  # noqa: E731
    where = {k: i for i, k in enumerate(key(got))}
    pairs = [(i, where[k]) for i, k in enumerate(key(ref)) if k in where]
    ri, gi = np.array(pairs, dtype=np.int64).reshape(-1, 2).T
    same = ref.angle[ri] == got.angle[gi]
    frac = same.sum() / max(len(ref), 1)
    assert frac >= min_identical, f"{same.sum()} of {len(ref)} keypoints identical in position, octave and angle"
    assert abs(len(got) - len(ref)) <= (1 - min_identical) * len(ref) + 1
    np.testing.assert_array_equal(got.desc[gi[same]], ref.desc[ri[same]])
    np.testing.assert_array_equal(got.response[gi[same]], ref.response[ri[same]])
    np.testing.assert_array_equal(got.size[gi[same]], ref.size[ri[same]])
    assert got.uv.dtype == np.float64 and got.octave.dtype == np.int32 and got.desc.dtype == np.uint8
    return frac


def _kitti_frames(kitti07, idx):
    return [cv2.imread(str(kitti07 / "rgb" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) for i in idx]


@pytest.mark.parametrize("backend", ORB_BACKENDS)
def test_kitti_frames_match_the_reference(kitti07, backend):
    fracs = []
    for img in _kitti_frames(kitti07, (0, 40, 80, 120, 159)):
        job = OrbJob(img)  # ORB-SLAM2's KITTI settings: 2000, 1.2, 8, 20, 7
        ref, got = run_job(job, backend="numpy"), run_job(job, backend=backend)
        assert 1900 <= len(ref) <= 2100
        fracs.append(assert_orb_contract(ref, got))
        assert got.kernel_ms is not None and got.kernel_ms > 0
    assert min(fracs) >= 0.995, fracs


@pytest.mark.parametrize("backend", ORB_BACKENDS)
def test_kitti_initialization_extractor(kitti07, backend):
    """The tracker's initialization extractor takes twice the features."""
    (img,) = _kitti_frames(kitti07, (7,))
    job = OrbJob(img, n_features=4000)
    ref = run_job(job, backend="numpy")
    assert len(ref) > 3500
    assert_orb_contract(ref, run_job(job, backend=backend))


def _sim_frames():
    from hetslam.sim import CAMERA, build_scene, scenario_poses
    from hetslam.sim.render import Renderer, finish_image

    out = []
    for name, idx in (("nonplanar", (0, 8)), ("corridor", (0,))):
        poses = scenario_poses(name, 16 if name == "nonplanar" else None)
        renderer = Renderer(build_scene(name, seed=0), CAMERA.K, CAMERA.width, CAMERA.height)
        for i in idx:
            image, _ = renderer.render(np.linalg.inv(poses[i]))
            out.append(finish_image(image, np.random.default_rng(i)))
    return out


@pytest.mark.parametrize("backend", ORB_BACKENDS)
def test_simulator_frames_match_the_reference(backend):
    for img in _sim_frames():
        job = OrbJob(img, n_features=1000)  # the simulator's settings.yaml
        ref = run_job(job, backend="numpy")
        assert len(ref) > 500
        assert_orb_contract(ref, run_job(job, backend=backend))


@pytest.mark.parametrize("backend", ORB_BACKENDS)
@pytest.mark.parametrize(
    "settings",
    [dict(n_features=500, scale_factor=1.3, n_levels=5, ini_th_fast=30, min_th_fast=10),
     dict(n_features=300, scale_factor=2.0, n_levels=2, ini_th_fast=12, min_th_fast=12),
     dict(n_features=1500, n_levels=1)],
)  # fmt: skip
def test_other_settings_and_sizes(backend, settings):
    for img in (texture(480, 640, seed=1), texture(161, 203, seed=2)):
        job = OrbJob(img, **settings)
        ref = run_job(job, backend="numpy")
        assert_orb_contract(ref, run_job(job, backend=backend))


@pytest.mark.parametrize("backend", ORB_BACKENDS)
def test_flat_image_has_no_keypoints(backend):
    got = run_job(OrbJob(np.full((200, 300), 90, np.uint8)), backend=backend)
    assert len(got) == 0 and got.desc.shape == (0, 32)


@pytest.mark.parametrize("backend", ORB_BACKENDS)
def test_repeated_jobs_are_deterministic(kitti07, backend):
    (img,) = _kitti_frames(kitti07, (3,))
    a, b = run_job(OrbJob(img), backend=backend), run_job(OrbJob(img), backend=backend)
    for name in ("uv", "octave", "angle", "response", "desc"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_pattern_probe_and_descriptor_model():
    """The pattern read off cv2.ORB.compute holds 256 distinct pairs inside the 31 px patch, and the
    kernels' model of the descriptor (pattern, blur, rotation, rounding) is cv2's, bit for bit."""
    p = orb_pattern()
    assert p.shape == (256, 4) and np.abs(p).max() <= 15
    assert len({tuple(r) for r in p.tolist()}) == 256
    check_model(p, n=600, seed=11)
    bad = p.copy()
    bad[17] = bad[17][[2, 3, 0, 1]]  # one pair swapped flips its bit everywhere
    with pytest.raises(Exception, match="differ from this cv2"):
        check_model(bad)



@pytest.mark.skipif(backend_unavailable_reason("opencl") is not None, reason=f"opencl: {backend_unavailable_reason('opencl')}")
@pytest.mark.parametrize("zero_copy, host_blur, wide, split, dev_qt, gather",
                         [(False, False, False, True, False, False), (True, False, True, True, False, None),
                          (True, True, False, True, False, False), (True, True, True, False, False, None),
                          (False, False, False, True, True, False), (True, True, True, True, True, None),
                          (True, True, True, True, False, None), (True, True, True, True, True, False)])  # fmt: skip
def test_opencl_paths_of_other_devices(kitti07, zero_copy, host_blur, wide, split, dev_qt, gather):
    """The paths a job can take (uploads as on a GPU, or host memory; the orb_blur kernel, or cv2's
    filter on the host; the portable uchar16 fast_scores, or PoCL's 64-byte one; level 0's FAST
    kernels queued before the other levels are resized and all levels' quadtrees in one call, or
    one launch per kernel and one quadtree call per level; the quadtree as the orb_quadtree kernel,
    or on the host; fast_weak's work-item per cell or per row of a cell; orb_describe's pattern pixels by AVX-512 gathers where the device's name says
    avx512 (gather None), or by scalar loads) give the reference's keypoints on this device."""
    from hetslam.accel.jobs import validate_orb
    from hetslam.accel.opencl_backend import get_runner
    from hetslam.accel.opencl_orb import OrbPipeline, orb_program_source
    from hetslam.accel.opencl_runtime import cl, has_fp64

    r = get_runner()
    pipe = OrbPipeline(cl, r.ctx, r.queue, r.device, zero_copy=zero_copy, fp64=has_fp64(r.device), name=r.caps.name,
                       host_blur=host_blur, wide=wide, early_level0=split, batch_quadtree=split, device_quadtree=dev_qt,
                       gather=gather)  # fmt: skip
    for img in _kitti_frames(kitti07, (20, 100)):
        job = OrbJob(img)
        with r.lock:
            got = pipe.run(validate_orb(job), "opencl")
        assert_orb_contract(run_job(job, backend="numpy"), got)
        assert ("orb_blur" in pipe.last_kernel_ms) == (not host_blur)
        assert pipe.early_level0 == split and pipe.batch_quadtree == split
        assert pipe.wide == wide and ("#define WIDE_SCORES" in orb_program_source(20, 7, True, wide=wide)) == wide
        assert ("orb_quadtree" in pipe.last_kernel_ms) == dev_qt
        assert pipe.cell_wg == (1 if wide else 32)  # fast_weak: a work-item per cell, or one per row of it
        assert pipe.gather == (wide and "avx512" in r.device.name.lower() if gather is None else gather)


@pytest.mark.skipif(backend_unavailable_reason("opencl") is not None, reason=f"opencl: {backend_unavailable_reason('opencl')}")
@pytest.mark.parametrize("n_features", [1, 5, 40, 300, 12000])
def test_device_quadtree_budgets(kitti07, n_features):
    """orb_quadtree (one work-item per level) against the reference's quadtree at budgets where
    levels get none or one feature, fewer than the strips (the first split overshoots), or more
    than there are corners (every corner kept)."""
    from hetslam.accel.jobs import validate_orb
    from hetslam.accel.opencl_backend import get_runner
    from hetslam.accel.opencl_orb import OrbPipeline
    from hetslam.accel.opencl_runtime import cl, has_fp64

    r = get_runner()
    pipe = OrbPipeline(cl, r.ctx, r.queue, r.device, zero_copy=r.zero_copy, fp64=has_fp64(r.device), name=r.caps.name,
                       device_quadtree=True)  # fmt: skip
    (img,) = _kitti_frames(kitti07, (60,))
    job = OrbJob(img, n_features=n_features)
    with r.lock:
        got = pipe.run(validate_orb(job), "opencl")
    ref = run_job(job, backend="numpy")
    assert "orb_quadtree" in pipe.last_kernel_ms
    for f in ("uv", "octave", "angle", "response", "size", "desc"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)


@pytest.mark.skipif(backend_unavailable_reason("opencl") is not None, reason=f"opencl: {backend_unavailable_reason('opencl')}")
def test_device_quadtree_overflow_falls_back_to_the_host(kitti07, monkeypatch):
    """A level whose kept keypoints do not fit orb_quadtree's slots makes the job redo its quadtree
    on the host: the same result as the reference, without orb_quadtree in the kernel times."""
    import dataclasses

    from hetslam.accel import opencl_orb
    from hetslam.accel.jobs import validate_orb
    from hetslam.accel.opencl_backend import get_runner
    from hetslam.accel.opencl_runtime import cl, has_fp64

    real = opencl_orb.quadtree_tables

    def one_slot_per_level(lay):
        qt = real(lay)
        qlv = qt.qlv.copy()
        qlv[:, 4], qlv[:, 5] = np.arange(len(qlv)), 1
        return dataclasses.replace(qt, qlv=qlv, n_slots=len(qlv))

    monkeypatch.setattr(opencl_orb, "quadtree_tables", one_slot_per_level)
    r = get_runner()
    pipe = opencl_orb.OrbPipeline(cl, r.ctx, r.queue, r.device, zero_copy=r.zero_copy, fp64=has_fp64(r.device),
                                  name=r.caps.name, device_quadtree=True)  # fmt: skip
    (img,) = _kitti_frames(kitti07, (30,))
    job = OrbJob(img)
    with r.lock:
        got = pipe.run(validate_orb(job), "opencl")
    assert "orb_quadtree" not in pipe.last_kernel_ms
    ref = run_job(job, backend="numpy")
    for f in ("uv", "octave", "angle", "response", "size", "desc"):
        np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)


def test_cuda_source_parses_as_cpp(tmp_path):
    """No GPU here, so orb.cu never compiles with NVRTC in this project's tests; this only checks
    that the assembled module (defines, orb_math.cl, orb.cu) parses and type-checks as C++ against
    a stub of the CUDA built-ins (tests/unit/data/cuda_stub.h)."""
    import shutil
    import subprocess
    from pathlib import Path

    from hetslam.accel.opencl_orb import orb_cuda_source

    gxx = shutil.which("g++")
    if gxx is None:
        pytest.skip("g++ not installed")
    src = tmp_path / "orb_module.cu"
    src.write_text(orb_cuda_source(20, 7))
    stub = Path(__file__).parent / "data" / "cuda_stub.h"
    r = subprocess.run([gxx, "-std=c++14", "-fsyntax-only", "-Wall", "-Werror", "-Wno-unused-function", "-include",
                        str(stub), "-x", "c++", str(src)], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
