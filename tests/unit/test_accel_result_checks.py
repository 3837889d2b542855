"""The client-side checks of a worker's answer (accel/result_checks.py): honest answers of the
reference pass, and each way of answering wrong is named."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hetslam.accel import NormalizeJob, OrbJob, RansacJob, run_job
from hetslam.accel.errors import AccelResultError
from hetslam.accel.result_checks import check_result
from hetslam.accel.scenes import two_view_scene


@pytest.fixture(scope="module")
def ransac():
    x1, x2, _ = two_view_scene(600, outliers=0.2, planar=0.5, seed=4)
    job = RansacJob(x1, x2, iterations=80, sigma=1.0, seed=4)
    return job, run_job(job)


def test_honest_ransac_results_pass(ransac):
    job, res = ransac
    for seed in range(5):  # the spot-checked iterations differ per draw
        check_result(job, res, np.random.default_rng(seed))
    x1, x2, _ = two_view_scene(300, outliers=0.3, seed=8)
    sets_job = RansacJob(x1, x2, iterations=20, sample_sets=run_job(RansacJob(x1, x2, 20, seed=1)).sample_sets)
    check_result(sets_job, run_job(sets_job))


def _best_model_under_another_iteration(job, res):
    """A consistent liar: the right best H and its true score and mask, claimed for an iteration
    whose sample set does not fit it (scores reversed, rh and model recomputed). Only re-fitting
    the claimed best iteration's sample set shows it."""
    scores_h = res.scores_h[::-1].copy()
    best = int(np.argmax(scores_h))
    assert best != res.best_iter_h
    return dataclasses.replace(res, scores_h=scores_h, counts_h=res.counts_h[::-1].copy(), best_iter_h=best)


@pytest.mark.parametrize("lie, match", [
    (lambda j, r: dataclasses.replace(r, H21=r.H21.T.copy(), F21=r.F21.T.copy()), "score_h: claimed"),
    (lambda j, r: dataclasses.replace(r, F21=r.F21.T.copy()), "score_f: claimed"),
    (lambda j, r: dataclasses.replace(r, inliers_h=~r.inliers_h), "inliers_h"),
    (lambda j, r: dataclasses.replace(r, best_iter_h=(r.best_iter_h + 1) % len(r.scores_h)), "best_iter_h"),
    (lambda j, r: dataclasses.replace(r, rh=1.0 - r.rh), "rh"),
    (lambda j, r: dataclasses.replace(r, model="F" if r.model == "H" else "H"), "model"),
    (lambda j, r: dataclasses.replace(r, scores_f=r.scores_f[:-1]), r"scores_f: shape"),
    (lambda j, r: dataclasses.replace(r, inliers_h=r.inliers_h.astype(np.uint8)), "inliers_h: dtype"),
    (lambda j, r: dataclasses.replace(r, scores_f=r.scores_f * 1.5, score_f=r.score_f * 1.5, rh=r.score_h / (r.score_h + 1.5 * r.score_f),
                                      model="H" if r.score_h / (r.score_h + 1.5 * r.score_f) > 0.4 else "F"), "score_f: claimed"),
    (_best_model_under_another_iteration, r"scores_h\[\d+\]: claimed"),
])  # fmt: skip
def test_wrong_ransac_results_are_named(ransac, lie, match):
    job, res = ransac
    with pytest.raises(AccelResultError, match="ransac_hf result " + match):
        check_result(job, lie(job, res), np.random.default_rng(0))


def test_normalize_results_are_checked():
    x1, x2, _ = two_view_scene(300, seed=3)
    job = NormalizeJob(x1, x2)
    res = run_job(job)
    check_result(job, res)
    check_result(NormalizeJob(x1, None), run_job(NormalizeJob(x1, None)))
    T = res.T1.copy()
    T[0, 2] += 0.5
    with pytest.raises(AccelResultError, match="points1n: not T1 applied"):
        check_result(job, dataclasses.replace(res, T1=T))
    with pytest.raises(AccelResultError, match="points2n: mean"):
        check_result(job, dataclasses.replace(res, points2n=res.points2n * 2, T2=np.diag([2.0, 2.0, 1.0]) @ res.T2))
    with pytest.raises(AccelResultError, match="T2: .* is not a positive scale"):
        check_result(job, dataclasses.replace(res, T2=res.T2.T.copy()))


@pytest.fixture(scope="module")
def orb(kitti07):
    import cv2

    img = cv2.imread(str(sorted((kitti07 / "rgb").glob("*.png"))[40]), cv2.IMREAD_GRAYSCALE)
    job = OrbJob(img, n_features=1000)
    return job, run_job(job)


@pytest.mark.parametrize("lie, match", [
    (lambda r: dataclasses.replace(r, uv=r.uv[:, ::-1].copy()), "uv: keypoints outside"),
    (lambda r: dataclasses.replace(r, octave=r.octave + 1), "octave: levels"),
    (lambda r: dataclasses.replace(r, octave=r.octave[::-1].copy()), "octave: keypoints not in level order|size"),
    (lambda r: dataclasses.replace(r, size=np.zeros_like(r.size)), "size"),
    (lambda r: dataclasses.replace(r, angle=r.angle + 360.0), "angle"),
    (lambda r: dataclasses.replace(r, response=-r.response - 1), "response"),
    (lambda r: dataclasses.replace(r, desc=r.desc[:-1]), r"desc: shape"),
    (lambda r: dataclasses.replace(r, octave=r.octave.astype(np.int64)), "octave: dtype"),
    (lambda r: dataclasses.replace(r, **{n: np.concatenate([getattr(r, n)] * 2) for n in ("uv", "octave", "angle", "response", "size", "desc")}),
     "count: 2"),
])  # fmt: skip
def test_wrong_orb_results_are_named(orb, lie, match):
    job, res = orb
    check_result(job, res)
    with pytest.raises(AccelResultError, match="orb_extract result " + match):
        check_result(job, lie(res))
