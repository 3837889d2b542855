"""The numpy reference against ORB-SLAM2's rules, written out point by point here."""

import numpy as np
import pytest

from hetslam.accel import AccelJobError, NormalizeJob, RansacJob, run_job, sample_sets
from hetslam.accel import reference as R
from hetslam.accel.scenes import two_view_scene


def test_normalize_follows_orbslam2_with_mean_absolute_deviation():
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 640, (500, 2))
    res = run_job(NormalizeJob(p, p[:300] * 2 + 5))
    mean = p.mean(axis=0)
    dev = np.abs(p - mean).sum(axis=0) / len(p)  # ORB-SLAM2 divides by N (the paper's eq. 2 does not)
    np.testing.assert_allclose(res.points1n, (p - mean) / dev)
    np.testing.assert_allclose(np.abs(res.points1n).mean(axis=0), [1.0, 1.0])
    ph = np.column_stack([p, np.ones(len(p))]) @ res.T1.T  # T1 maps pixels to the normalized points
    np.testing.assert_allclose(ph[:, :2], res.points1n, atol=1e-12)
    assert res.points2n.shape == (300, 2)


def _swap_remove_sets(n, iterations, seed):
    """The documented generator, written as ORB-SLAM2's loop (one iteration at a time)."""
    rng = np.random.default_rng(seed)
    draws = [rng.integers(0, n - j, size=iterations) for j in range(8)]
    out = []
    for it in range(iterations):
        avail = list(range(n))
        row = []
        for j in range(8):
            r = int(draws[j][it])
            row.append(avail[r])
            avail[r] = avail[-1]
            avail.pop()
        out.append(row)
    return np.array(out)


@pytest.mark.parametrize("n", [8, 9, 50, 2000, 8192])
@pytest.mark.parametrize("iterations", [1, 7, 60])
def test_sample_sets_are_the_specified_swap_remove_draw(n, iterations):
    s = sample_sets(n, iterations, seed=7)
    assert s.shape == (iterations, 8) and s.dtype == np.int32
    np.testing.assert_array_equal(s, _swap_remove_sets(n, iterations, 7))
    s = sample_sets(n, 60, seed=7)
    assert all(len(set(row)) == 8 for row in s.tolist())
    assert s.min() >= 0 and s.max() < n
    assert not np.array_equal(s, sample_sets(n, 60, seed=8)) or n == 8


def _check_h_loop(H21, H12, x1, x2, sigma):
    """CheckHomography as ORB-SLAM2 writes it, one match at a time."""
    th, inv = 5.991, 1 / sigma**2
    score, inl = 0.0, []
    for (u1, v1), (u2, v2) in zip(x1, x2):
        w = H12[2] @ [u2, v2, 1]
        e1 = ((u1 - (H12[0] @ [u2, v2, 1]) / w) ** 2 + (v1 - (H12[1] @ [u2, v2, 1]) / w) ** 2) * inv
        w = H21[2] @ [u1, v1, 1]
        e2 = ((u2 - (H21[0] @ [u1, v1, 1]) / w) ** 2 + (v2 - (H21[1] @ [u1, v1, 1]) / w) ** 2) * inv
        ok = True
        for e in (e1, e2):
            if e > th:
                ok = False
            else:
                score += th - e
        inl.append(ok)
    return score, np.array(inl)


def _check_f_loop(F, x1, x2, sigma):
    th, ths, inv = 3.841, 5.991, 1 / sigma**2
    score, inl = 0.0, []
    for (u1, v1), (u2, v2) in zip(x1, x2):
        a2, b2, c2 = F @ [u1, v1, 1]
        e1 = (a2 * u2 + b2 * v2 + c2) ** 2 / (a2 * a2 + b2 * b2) * inv
        a1, b1, c1 = np.array([u2, v2, 1]) @ F
        e2 = (a1 * u1 + b1 * v1 + c1) ** 2 / (a1 * a1 + b1 * b1) * inv
        ok = True
        for e in (e1, e2):
            if e > th:
                ok = False
            else:
                score += ths - e
        inl.append(ok)
    return score, np.array(inl)


def test_scores_and_masks_match_a_per_match_loop():
    x1, x2, _ = two_view_scene(150, planar=0.6, outliers=0.3, seed=3)
    res = run_job(RansacJob(x1, x2, iterations=40, seed=1))
    sh, ih = _check_h_loop(res.H21, np.linalg.inv(res.H21), x1, x2, 1.0)
    sf, if_ = _check_f_loop(res.F21, x1, x2, 1.0)
    assert sh == pytest.approx(res.score_h, rel=1e-9) and sf == pytest.approx(res.score_f, rel=1e-9)
    np.testing.assert_array_equal(ih, res.inliers_h)
    np.testing.assert_array_equal(if_, res.inliers_f)
    assert res.counts_h[res.best_iter_h] == ih.sum() and res.counts_f[res.best_iter_f] == if_.sum()
    # the best is the first maximum
    assert res.best_iter_h == int(np.flatnonzero(res.scores_h == res.scores_h.max())[0])
    assert res.rh == pytest.approx(res.score_h / (res.score_h + res.score_f))


def test_noise_free_scenes_recover_the_true_models():
    x1, x2, _ = two_view_scene(400, planar=0.0, noise_px=0.0, seed=5)
    res = run_job(RansacJob(x1, x2, iterations=30, seed=0))
    assert res.inliers_f.all()
    h = np.column_stack([x1, np.ones(len(x1))]) @ res.F21.T
    assert np.abs((np.column_stack([x2, np.ones(len(x2))]) * h).sum(axis=1)).max() < 1e-6 * np.abs(h).max()
    x1, x2, _ = two_view_scene(400, planar=1.0, noise_px=0.0, seed=5)
    res = run_job(RansacJob(x1, x2, iterations=30, seed=0))
    assert res.inliers_h.all() and res.model == "H"
    p = np.column_stack([x1, np.ones(len(x1))]) @ res.H21.T
    np.testing.assert_allclose(p[:, :2] / p[:, 2:], x2, atol=1e-6)


@pytest.mark.parametrize("planar,noise,model", [(1.0, 0.5, "H"), (0.0, 1.0, "F")])
def test_model_selection(planar, noise, model):
    x1, x2, _ = two_view_scene(1000, planar=planar, outliers=0.2, noise_px=noise, seed=2)
    assert run_job(RansacJob(x1, x2, iterations=200, seed=0)).model == model


def test_explicit_sets_override_the_seed_and_degenerate_samples_score_zero():
    x1, x2, _ = two_view_scene(100, planar=0.5, outliers=0.1, seed=4)
    x1[:8, 1] = 3.0 * x1[:8, 0] + 1.0  # matches 0..7: collinear in image 1
    sets = sample_sets(100, 20, seed=9)
    sets[3] = np.arange(8)
    a = run_job(RansacJob(x1, x2, iterations=20, sample_sets=sets, seed=123))
    b = run_job(RansacJob(x1, x2, iterations=20, sample_sets=sets))
    np.testing.assert_array_equal(a.scores_h, b.scores_h)
    np.testing.assert_array_equal(a.sample_sets, sets)
    assert a.scores_h[3] == 0.0 and a.counts_h[3] == 0  # the collinear sample's H is degenerate
    c = run_job(RansacJob(x1, x2, iterations=20, seed=123))
    assert not np.array_equal(c.scores_h, a.scores_h)


def test_permuted_sets_give_identical_hypotheses():
    x1, x2, _ = two_view_scene(60, seed=8)
    sets = sample_sets(60, 6, seed=0)
    sets[4] = sets[1][::-1]
    r = run_job(RansacJob(x1, x2, iterations=6, sample_sets=sets))
    assert r.scores_h[4] == r.scores_h[1] and r.scores_f[4] == r.scores_f[1]
    assert r.best_iter_h != 4 and r.best_iter_f != 4  # the first of equal scores wins


def test_best_iteration_rule():
    assert R.best_iteration(np.array([0.0, 2.0, 5.0, 5.0, 1.0])) == 2
    assert R.best_iteration(np.zeros(4)) == -1


def test_all_degenerate_job_is_an_error():
    rng = np.random.default_rng(0)
    x1 = rng.uniform(0, 600, (40, 2))
    x2 = rng.uniform(0, 600, (40, 2))  # unrelated points: no hypothesis fits any other match
    sets = np.tile(np.arange(8), (5, 1))
    x2[:8] = x2[0] + rng.normal(0, 1e-9, (8, 2))  # every sample: 8 coincident points in image 2
    with pytest.raises(AccelJobError, match="degenerate"):
        run_job(RansacJob(x1, x2, iterations=5, sample_sets=sets))
