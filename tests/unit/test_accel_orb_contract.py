"""The orb_extract job contract: the numpy reference is hetslam.features.ORBExtractor as a job, and a
bad job is an AccelJobError naming the field on every backend."""

import json

import numpy as np
import pytest
from _features_synth import texture
from accel_helpers import DEVICE_BACKENDS

from hetslam.accel import AccelJobError, OrbJob, OrbResult, list_devices, run_job
from hetslam.features import Keypoints, ORBExtractor

BACKENDS = ["numpy", *DEVICE_BACKENDS]
IMG = texture(240, 320, seed=3)


def test_numpy_reference_is_the_extractor():
    ref = ORBExtractor(1000, 1.2, 8, 20, 7).extract(IMG)
    res = run_job(OrbJob(IMG, n_features=1000), backend="numpy")
    assert isinstance(res, OrbResult) and res.backend == "numpy" and res.kernel_ms is None
    assert len(res) == len(ref) > 500
    for name in ("uv", "octave", "angle", "response", "size", "desc"):
        np.testing.assert_array_equal(getattr(res, name), getattr(ref, name), err_msg=name)
    assert res.octave.dtype == np.int32 and res.desc.dtype == np.uint8 and res.desc.shape == (len(res), 32)


def test_settings_reach_the_extractor():
    a = run_job(OrbJob(IMG, n_features=300, n_levels=4, scale_factor=1.3, ini_th_fast=30, min_th_fast=10))
    ref = ORBExtractor(300, 1.3, 4, 30, 10).extract(IMG)
    np.testing.assert_array_equal(a.uv, ref.uv)
    np.testing.assert_array_equal(a.desc, ref.desc)
    assert a.octave.max() == 3


def test_to_keypoints_and_to_dict():
    res = run_job(OrbJob(IMG, n_features=200))
    kp = res.to_keypoints()
    assert isinstance(kp, Keypoints) and len(kp) == len(res)
    np.testing.assert_array_equal(kp.desc, res.desc)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["n"] == len(res) and d["backend"] == "numpy"
    assert bytes.fromhex(d["desc"][5]) == bytes(res.desc[5])
    np.testing.assert_array_equal(np.array(d["uv"]), res.uv)


def test_numpy_device_lists_orb_extract():
    assert "orb_extract" in next(d for d in list_devices(("numpy",))).jobs


def _bad_orb_jobs():
    return {
        "missing image": (OrbJob(None), "image: missing"),
        "float image": (OrbJob(IMG.astype(np.float32)), "image: dtype float32"),
        "color image": (OrbJob(np.dstack([IMG] * 3)), r"image: shape \(240, 320, 3\)"),
        "1-D image": (OrbJob(IMG.ravel()), "image: shape"),
        "empty image": (OrbJob(np.zeros((0, 320), np.uint8)), "image: empty"),
        "too small for the pyramid": (OrbJob(np.zeros((100, 200), np.uint8)), "too small for 8 levels"),
        "too large": (OrbJob(np.zeros((10, 9000), np.uint8)), "at most 8192"),
        "n_features 0": (OrbJob(IMG, n_features=0), "n_features: 0"),
        "n_features float": (OrbJob(IMG, n_features=20.5), "n_features: 20.5 is not an integer"),
        "n_features bool": (OrbJob(IMG, n_features=True), "n_features"),
        "scale_factor 1": (OrbJob(IMG, scale_factor=1.0), "scale_factor: 1.0"),
        "scale_factor NaN": (OrbJob(IMG, scale_factor=float("nan")), "scale_factor"),
        "scale_factor string": (OrbJob(IMG, scale_factor="1.2"), "scale_factor: '1.2' is not a number"),
        "n_levels 0": (OrbJob(IMG, n_levels=0), "n_levels: 0"),
        "n_levels 100": (OrbJob(IMG, n_levels=100), "n_levels: 100"),
        "ini_th_fast 256": (OrbJob(IMG, ini_th_fast=256), "ini_th_fast: 256"),
        "min_th_fast 0": (OrbJob(IMG, min_th_fast=0), "min_th_fast: 0"),
        "min above ini": (OrbJob(IMG, ini_th_fast=10, min_th_fast=12), "min_th_fast: 12 > ini_th_fast 10"),
    }


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("case", list(_bad_orb_jobs()))
def test_bad_orb_job(backend, case):
    job, message = _bad_orb_jobs()[case]
    with pytest.raises(AccelJobError, match=message):
        run_job(job, backend=backend)


def test_smallest_image_the_pyramid_allows():
    """Level 7 of a 138x138 image is cvRound(138 / 1.2**7) = 39 px: the least accepted; 137 is refused."""
    rng = np.random.default_rng(0)
    ok = rng.integers(0, 256, (138, 138), dtype=np.uint8)
    assert len(run_job(OrbJob(ok, n_features=100))) > 0
    with pytest.raises(AccelJobError, match="level 7 would be 38x38, at least 39x39"):
        run_job(OrbJob(ok[:137, :137]))


def _cli(argv, capsys):
    import argparse

    from hetslam.accel import cli

    p = argparse.ArgumentParser(prog="hetslam")
    cli.add_commands(p.add_subparsers(dest="command"))
    args = p.parse_args(argv)
    rc = args.func(args)
    return rc, capsys.readouterr().out


def test_cli_orb_writes_the_arrays(tmp_path, capsys):
    import cv2

    f = tmp_path / "frame.png"
    cv2.imwrite(str(f), IMG)
    out = tmp_path / "kp.npz"
    rc, text = _cli(["accel", "orb", str(f), "--n-features", "400", "--out", str(out), "--json"], capsys)
    d = json.loads(text)
    ref = run_job(OrbJob(IMG, n_features=400))
    assert rc == 0 and d["keypoints"] == len(ref) and sum(d["per_level"]) == len(ref) and d["backend"] == "numpy"
    arr = np.load(out)
    for name in ("uv", "octave", "angle", "response", "desc"):
        np.testing.assert_array_equal(arr[name], getattr(ref, name))
    assert arr["desc"].shape == (len(ref), 32) and arr["desc"].dtype == np.uint8
    with pytest.raises(AccelJobError, match="does not exist"):
        _cli(["accel", "orb", str(tmp_path / "missing.png")], capsys)
    with pytest.raises(AccelJobError, match="n_levels: 0"):
        _cli(["accel", "orb", str(f), "--n-levels", "0"], capsys)


def test_bench_orb_rows_beside_cv2():
    from hetslam.bench.accel import CV2_ORB, orb_rows
    from hetslam.accel.backends import list_devices

    targets = [(f"{d.backend}:{d.name}", d.backend, d.name, d) for d in list_devices(("numpy",))]
    rows = orb_rows(IMG, targets, repeats=2)
    assert [r["target"] for r in rows] == ["numpy:numpy", CV2_ORB]
    assert all(r["median_ms"] > 0 for r in rows) and rows[1]["ratio_to_cv2"] == 1.0
