import numpy as np
import pytest

from hetslam.accel import sample_sets
from hetslam.errors import DegenerateGeometryError
from hetslam.geometry import rotation_angle_deg
from geometry_scenes import two_view_scene
from hetslam.initializer import InitResult, initialize


def t_angle_deg(t, t_true):
    c = t @ t_true / (np.linalg.norm(t) * np.linalg.norm(t_true))
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def assert_recovered(r: InitResult, s):
    assert r.ok, r.reason
    assert r.reason == ""
    assert rotation_angle_deg(r.R21 @ s.R21.T) < 1.0
    assert t_angle_deg(r.t21, s.t21) < 3.0
    tri = r.triangulated
    assert r.n_triangulated == tri.sum() > 0.6 * (~s.outlier).sum()
    assert tri[s.outlier].mean() < 0.02  # outliers are (almost) never triangulated
    good = tri & ~s.outlier
    scale = np.linalg.norm(s.t21)  # reconstruction has |t21| = 1
    rel = np.linalg.norm(r.points[good] * scale - s.points[good], axis=1) / np.linalg.norm(s.points[good], axis=1)
    assert np.median(rel) < 0.05
    assert np.all(np.isnan(r.points[~tri]))


def test_planar_scene_chooses_h_and_recovers_motion():
    s = two_view_scene(n=800, planar=True, noise_px=0.5, outlier_ratio=0.2, seed=1)
    r = initialize(s.x1, s.x2, s.K, seed=1)
    assert r.model == "H" and r.ransac.rh > 0.40
    assert_recovered(r, s)


def test_non_planar_scene_chooses_f_and_recovers_motion():
    s = two_view_scene(n=800, planar=False, noise_px=0.3, outlier_ratio=0.2, seed=2)
    r = initialize(s.x1, s.x2, s.K, seed=2)
    assert r.model == "F" and r.ransac.rh <= 0.40
    assert_recovered(r, s)


def test_non_planar_scene_at_half_pixel_noise_still_chooses_f():
    s = two_view_scene(n=800, planar=False, noise_px=0.5, outlier_ratio=0.2, seed=3)
    r = initialize(s.x1, s.x2, s.K, seed=3)
    assert r.model == "F"


def test_explicit_sample_sets_equal_seeded_run():
    s = two_view_scene(n=300, planar=True, noise_px=0.5, outlier_ratio=0.1, seed=4)
    a = initialize(s.x1, s.x2, s.K, iterations=50, seed=7)
    b = initialize(s.x1, s.x2, s.K, iterations=50, sample_sets=sample_sets(300, 50, 7))
    assert a.ok == b.ok and a.model == b.model
    np.testing.assert_array_equal(a.triangulated, b.triangulated)
    np.testing.assert_allclose(a.R21, b.R21)


def test_too_few_matches_reason():
    s = two_view_scene(n=12, seed=5)
    r = initialize(s.x1, s.x2, s.K)
    assert not r.ok and r.reason == "too few matches (12 < 100)"
    assert r.model is None and r.ransac is None and r.triangulated.shape == (12,)


def test_pure_rotation_fails_with_parallax_reason():
    s = two_view_scene(n=600, noise_px=0.5, outlier_ratio=0.1, translation=(0.0, 0.0, 0.0),
                       rotation_deg=(0.0, 1.0, 0.0), seed=6)
    r = initialize(s.x1, s.x2, s.K)
    assert not r.ok
    assert "low parallax (" in r.reason


def test_malformed_input_raises():
    with pytest.raises(DegenerateGeometryError, match="equal shape"):
        initialize(np.zeros((200, 2)), np.zeros((199, 2)), np.eye(3))
    with pytest.raises(DegenerateGeometryError, match="3x3"):
        initialize(np.zeros((200, 2)), np.zeros((200, 2)), np.eye(4))
