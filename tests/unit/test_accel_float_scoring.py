"""score_hf in float with exact selection (ransac.cl, opencl_runtime.score_bounds): every score the
device returns is within its bound of the exact one, the candidates are re-scored in double, ties
and the all-candidates fallback pick the first iteration, and counts stay honest."""

import warnings

import numpy as np
import pytest
from accel_helpers import DEVICE_BACKENDS, assert_same_ransac

from hetslam.accel import RansacJob, fpga_backend, opencl_backend, run_job, sample_sets
from hetslam.accel.scenes import two_view_scene

warnings.filterwarnings("ignore", message="Non-empty compiler output")
OPENCL = [b for b in ("opencl", "fpga") if b in DEVICE_BACKENDS]
needs_opencl = pytest.mark.skipif(not OPENCL, reason="no OpenCL device with fp64 on this machine")
K_KITTI = np.array([[718.856, 0.0, 607.19], [0.0, 718.856, 185.22], [0.0, 0.0, 1.0]])


def _runner(backend):
    return opencl_backend.get_runner() if backend == "opencl" else fpga_backend.get_runner()


def _scene(kind, n, outliers, seed):
    if kind == "forward":  # KITTI-like: wide image, forward motion, the epipole among the matches
        return two_view_scene(n, planar=0.0, outliers=outliers, seed=seed, K=K_KITTI, width=1241, height=376,
                              translation=(0.0, 0.0, -0.3))[:2]  # fmt: skip
    return two_view_scene(n, planar=0.5 if kind == "mixed" else 0.0, outliers=outliers, seed=seed)[:2]


@needs_opencl
@pytest.mark.parametrize("backend", OPENCL)
@pytest.mark.parametrize(
    "kind,n,outliers,sigma,seed",
    [("lateral", 2000, 0.2, 1.0, 0), ("forward", 2000, 0.3, 0.5, 1), ("forward", 4096, 0.1, 1.0, 2),
     ("mixed", 500, 0.5, 2.0, 3), ("lateral", 64, 0.0, 0.5, 4), ("forward", 1000, 0.4, 2.0, 5)],
)  # fmt: skip
def test_every_score_is_within_its_bound_with_a_margin(backend, kind, n, outliers, sigma, seed):
    x1, x2 = _scene(kind, n, outliers, seed)
    it = 200 if n <= 2000 else 60
    job = RansacJob(x1, x2, iterations=it, sigma=sigma, sample_sets=sample_sets(n, it, seed))
    ref, got = run_job(job), run_job(job, backend=backend)
    bounds = _runner(backend).last_score_bounds
    assert_same_ransac(ref, got, n)
    for m, (a, b) in enumerate(((ref.scores_h, got.scores_h), (ref.scores_f, got.scores_f))):
        # the float scores of the hypotheses not re-scored, and the double ones of the candidates
        assert np.all(np.abs(b - a) <= bounds[m] / 4 + 1e-9 * max(1.0, a.max()))
    for best, a, b in ((ref.best_iter_h, ref.counts_h, got.counts_h), (ref.best_iter_f, ref.counts_f, got.counts_f)):
        assert best < 0 or a[best] == b[best]  # the best is re-counted in double
    np.testing.assert_array_equal(got.counts_f, ref.counts_f)  # terms near 3.841 are classified in double
    assert np.abs(got.counts_h - ref.counts_h).max() <= max(1, 0.001 * n)  # H terms within delta_h of 5.991: float


@needs_opencl
@pytest.mark.parametrize("backend", OPENCL)
def test_tied_best_hypotheses_choose_the_first(backend):
    x1, x2 = _scene("lateral", 1500, 0.2, 7)
    sets = sample_sets(1500, 60, seed=8)
    best = run_job(RansacJob(x1, x2, iterations=60, sample_sets=sets))
    for col, bi in ((0, best.best_iter_h), (1, best.best_iter_f)):
        tied = sets.copy()
        tied[[41, 7, 52]] = sets[bi][[[7, 6, 5, 4, 3, 2, 1, 0], [1, 0, 3, 2, 5, 4, 7, 6], list(range(8))]]
        job = RansacJob(x1, x2, iterations=60, sample_sets=tied)
        ref, got = run_job(job), run_job(job, backend=backend)
        assert_same_ransac(ref, got, 1500)
        assert (ref.best_iter_h, ref.best_iter_f)[col] == min(7, bi)  # permuted sets score bitwise the same


@needs_opencl
@pytest.mark.parametrize("backend", OPENCL)
def test_more_candidates_than_the_list_holds_scan_all_iterations(backend):
    x1, x2 = _scene("mixed", 800, 0.3, 9)
    one = sample_sets(800, 1, seed=10)[0]
    rng = np.random.default_rng(11)
    sets = np.array([rng.permutation(one) for _ in range(150)])  # 150 identical hypotheses (> CAND_MAX = 64)
    sets[100] = sample_sets(800, 1, seed=12)[0]
    job = RansacJob(x1, x2, iterations=150, sample_sets=sets)
    ref, got = run_job(job), run_job(job, backend=backend)
    assert_same_ransac(ref, got, 800)
    assert got.best_iter_f in (0, 100) and got.scores_f[0] > 0  # 149 tied F candidates: the scan path
    np.testing.assert_array_equal(got.inliers_f, ref.inliers_f)


@needs_opencl
def test_double_scoring_still_builds_and_agrees():
    x1, x2 = _scene("forward", 1000, 0.2, 13)
    job = RansacJob(x1, x2, iterations=100, sigma=1.0, seed=14)
    runner = opencl_backend.get_runner(score_real="double")
    assert runner.score_real == "double"
    got = runner.ransac(job)
    assert_same_ransac(run_job(job), got, 1000)
    assert runner.last_score_bounds.max() < 1e-2  # double: ~1e-6 per active term
