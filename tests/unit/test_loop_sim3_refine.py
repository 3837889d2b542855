"""Sim(3) refinement (ORB-SLAM2 OptimizeSim3) on exact synthetic matches with noise and outliers."""

import numpy as np
import pytest

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry import rotation_angle_deg, sim3_ransac, so3_exp
from hetslam.loop.sim3_refine import refine_sim3

K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])


def project(P):
    return (P[:, :2] / P[:, 2:]) * 500.0 + [320, 240]


def scene(rng, n=150, outliers=20):
    s, R, t = 1.7, so3_exp(np.array([0.05, -0.3, 0.02])), np.array([0.4, -0.1, 0.3])
    P1 = np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(3, 8, n)])
    P2 = s * P1 @ R.T + t
    uv1 = project(P1) + rng.normal(0, 0.7, (n, 2))
    uv2 = project(P2) + rng.normal(0, 0.7, (n, 2))
    bad = rng.choice(n, outliers, replace=False)
    P2[bad] += rng.normal(0, 0.8, (outliers, 3))  # wrong matches
    truth = np.ones(n, bool)
    truth[bad] = False
    return (s, R, t), P1, P2, uv1, uv2, truth


def test_refinement_recovers_the_similarity_and_the_outliers():
    rng = np.random.default_rng(0)
    (s, R, t), P1, P2, uv1, uv2, truth = scene(rng)
    # a perturbed start, as a 3-point RANSAC hypothesis would be
    s0, R0, t0 = s * 1.05, so3_exp(np.array([0.02, 0.01, -0.02])) @ R, t + [0.05, -0.03, 0.04]
    ref = refine_sim3(s0, R0, t0, P1, P2, uv1, uv2, K, K)
    assert abs(ref.s / s - 1) < 0.01
    assert rotation_angle_deg(ref.R @ R.T) < 0.2
    assert np.linalg.norm(ref.t - t) < 0.02
    assert ref.n_inliers == ref.inliers.sum()
    assert np.mean(ref.inliers[truth]) > 0.97 and not ref.inliers[~truth].any()


def test_refinement_after_sim3_ransac_and_fixed_scale():
    rng = np.random.default_rng(1)
    (s, R, t), P1, P2, uv1, uv2, truth = scene(rng)
    r = sim3_ransac(P1, P2, uv1, uv2, K, K, seed=0)
    ref = refine_sim3(r.s, r.R, r.t, P1, P2, uv1, uv2, K, K)
    assert ref.n_inliers >= r.n_inliers - 2 and abs(ref.s / s - 1) < 0.01
    # with the scale held, a wrong start scale stays put and the rotation is still refined
    fixed = refine_sim3(1.0, R, t, P1, P2 / s, uv1, uv2, K, K, fix_scale=True)
    assert fixed.s == 1.0 and rotation_angle_deg(fixed.R @ R.T) < 0.2


def test_too_few_surviving_matches_give_no_inliers():
    rng = np.random.default_rng(2)
    (s, R, t), P1, P2, uv1, uv2, _ = scene(rng, n=30, outliers=0)
    shuffled = rng.permutation(len(P2))  # every match wrong: nothing fits one similarity
    wrong = refine_sim3(s, R, t, P1, P2[shuffled], uv1, uv2[shuffled], K, K)
    assert wrong.n_inliers == 0 and wrong.s == s
    assert refine_sim3(s, R, t, P1[:5], P2[:5], uv1[:5], uv2[:5], K, K).n_inliers == 0


def test_bad_input():
    with pytest.raises(DegenerateGeometryError, match="need"):
        refine_sim3(1.0, np.eye(3), np.zeros(3), np.zeros((5, 3)), np.zeros((4, 3)), np.zeros((5, 2)),
                    np.zeros((5, 2)), K, K)
    with pytest.raises(DegenerateGeometryError, match="scale"):
        refine_sim3(0.0, np.eye(3), np.zeros(3), np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((5, 2)),
                    np.zeros((5, 2)), K, K)
