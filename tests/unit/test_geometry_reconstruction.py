import numpy as np
import pytest

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry import check_rt, homography_motions, reconstruct_f, reconstruct_h, rotation_angle_deg, skew
from geometry_scenes import two_view_scene

PLANE_N = np.array([np.sin(np.radians(20)), 0.0, np.cos(np.radians(20))])  # synthetic.py's plane, d = 4


def true_F(s):
    Kinv = np.linalg.inv(s.K)
    return Kinv.T @ skew(s.t21) @ s.R21 @ Kinv


def true_H(s):
    return s.K @ (s.R21 + np.outer(s.t21, PLANE_N) / 4.0) @ np.linalg.inv(s.K)


def angle_between(a, b):
    c = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def assert_recovers(rec, s, inliers):
    assert rec.ok, rec.reason
    assert rotation_angle_deg(rec.R21 @ s.R21.T) < 0.5
    assert angle_between(rec.t21, s.t21) < 3.0
    assert np.isclose(np.linalg.norm(rec.t21), 1.0)
    tri = rec.triangulated
    assert tri.sum() > 0.8 * inliers.sum()
    assert not np.any(tri & ~inliers)
    # points up to scale: the reconstruction has |t| = 1
    scale = np.linalg.norm(s.t21)
    err = np.linalg.norm(rec.points[tri] * scale - s.points[tri], axis=1) / np.linalg.norm(s.points[tri], axis=1)
    assert np.median(err) < 0.05


def test_check_rt_prefers_true_motion_and_reports_parallax():
    s = two_view_scene(n=400, noise_px=0.5, outlier_ratio=0.0, seed=11)
    inl = np.ones(400, bool)
    t = s.t21 / np.linalg.norm(s.t21)
    n_true, pts, good, par = check_rt(s.R21, t, s.x1, s.x2, inl, s.K)
    n_flip, _, _, _ = check_rt(s.R21, -t, s.x1, s.x2, inl, s.K)
    assert n_true > 380 and n_flip < 20
    assert good.sum() == n_true  # every point of this scene has measurable parallax
    assert 2.0 < par < 15.0
    assert np.all(np.isnan(pts[~good]))


def test_check_rt_rejects_far_reprojection():
    s = two_view_scene(n=100, noise_px=0.0, outlier_ratio=0.0, seed=12)
    x2 = s.x2.copy()
    x2[:10] += 5.0  # 5 px in both axes -> never within 4 px^2 in the second image
    t = s.t21 / np.linalg.norm(s.t21)
    n, _, good, _ = check_rt(s.R21, t, s.x1, x2, np.ones(100, bool), s.K)
    assert n == 90 and not good[:10].any()


def test_check_rt_validates_mask():
    s = two_view_scene(n=20, seed=1)
    with pytest.raises(DegenerateGeometryError, match="bool mask"):
        check_rt(s.R21, s.t21, s.x1, s.x2, np.ones(20), s.K)


def test_reconstruct_f_non_planar_with_outliers():
    s = two_view_scene(n=600, planar=False, noise_px=0.5, outlier_ratio=0.2, seed=13)
    inliers = ~s.outlier
    rec = reconstruct_f(true_F(s), inliers, s.x1, s.x2, s.K)
    assert_recovers(rec, s, inliers)
    counts = sorted(h[0] for h in rec.hypotheses)
    assert counts[-2] < 0.7 * counts[-1]


def test_reconstruct_h_planar_with_outliers():
    s = two_view_scene(n=600, planar=True, noise_px=0.5, outlier_ratio=0.2, seed=14)
    inliers = ~s.outlier
    rec = reconstruct_h(true_H(s), inliers, s.x1, s.x2, s.K)
    assert_recovers(rec, s, inliers)
    assert len(rec.hypotheses) == 8


def test_homography_motions_contain_truth():
    s = two_view_scene(n=10, planar=True, seed=15)
    motions = homography_motions(true_H(s) * 2.5, s.K)  # any scale of H
    assert len(motions) == 8
    errs = [rotation_angle_deg(R @ s.R21.T) + angle_between(t, s.t21) + angle_between(n, PLANE_N)
            for R, t, n in motions]
    assert min(errs) < 1e-6


def test_homography_of_pure_rotation_is_rejected():
    s = two_view_scene(n=10, seed=16)
    H = s.K @ s.R21 @ np.linalg.inv(s.K)  # singular values all equal
    with pytest.raises(DegenerateGeometryError, match="repeat"):
        homography_motions(H, s.K)
    rec = reconstruct_h(H, np.ones(10, bool), s.x1, s.x2, s.K)
    assert not rec.ok and "cannot be decomposed" in rec.reason


def test_reconstruct_f_low_parallax_reason():
    s = two_view_scene(n=400, noise_px=0.3, outlier_ratio=0.0, translation=(0.04, 0.0, 0.0),
                       rotation_deg=(0.0, 0.5, 0.0), seed=17)
    rec = reconstruct_f(true_F(s), np.ones(400, bool), s.x1, s.x2, s.K, min_parallax=1.0)
    assert not rec.ok
    assert rec.reason.startswith("low parallax (0.") and rec.reason.endswith("deg < 1.0)")
    assert rec.parallax_deg < 1.0


def test_reconstruct_f_too_few_points_reason():
    s = two_view_scene(n=40, noise_px=0.3, outlier_ratio=0.0, seed=18)
    rec = reconstruct_f(true_F(s), np.ones(40, bool), s.x1, s.x2, s.K, min_triangulated=50)
    assert not rec.ok and "too few points triangulated from F (" in rec.reason and "< 50" in rec.reason
