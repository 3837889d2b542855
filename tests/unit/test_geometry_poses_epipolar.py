import numpy as np
import pytest

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry import (
    decompose_essential,
    epipolar_line_distance_sq,
    essential_from_fundamental,
    fundamental_from_poses,
    invert_pose,
    make_pose,
    scale_motion,
    se3_exp,
    se3_log,
    skew,
    so3_exp,
    so3_log,
    triangulate,
)
from geometry_scenes import K_TUM1, project, two_view_scene


def random_pose(rng, angle=0.5, trans=1.0):
    return make_pose(so3_exp(rng.normal(size=3) * angle), rng.normal(size=3) * trans)


def test_invert_pose_composes_to_identity():
    rng = np.random.default_rng(1)
    T = random_pose(rng)
    np.testing.assert_allclose(T @ invert_pose(T), np.eye(4), atol=1e-12)


@pytest.mark.parametrize("angle", [1e-12, 0.3, 2.0, np.pi - 1e-7])
def test_so3_and_se3_round_trip(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    w = axis * angle
    R = so3_exp(w)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(so3_exp(so3_log(R)), R, atol=1e-9)
    xi = np.concatenate([[0.1, -2.0, 0.5], w])
    np.testing.assert_allclose(se3_exp(se3_log(se3_exp(xi))), se3_exp(xi), atol=1e-9)


def test_scale_motion_repeats_and_divides_a_motion():
    rng = np.random.default_rng(3)
    T = random_pose(rng, angle=0.2, trans=1.0)
    assert scale_motion(T, 1) is not None and np.array_equal(scale_motion(T, 1), T)  # bit for bit
    np.testing.assert_allclose(scale_motion(T, 2), T @ T, atol=1e-12)
    np.testing.assert_allclose(scale_motion(T, 3), T @ T @ T, atol=1e-12)
    half = scale_motion(T, 0.5)
    np.testing.assert_allclose(half @ half, T, atol=1e-12)
    np.testing.assert_allclose(scale_motion(scale_motion(T, 1 / 3), 3), T, atol=1e-12)
    np.testing.assert_allclose(scale_motion(np.eye(4), 5), np.eye(4), atol=1e-15)


def test_skew_is_cross_product():
    a, b = np.array([1.0, 2.0, 3.0]), np.array([-0.5, 4.0, 0.2])
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b))


def test_triangulate_recovers_points_exactly_without_noise():
    s = two_view_scene(n=200, noise_px=0.0, outlier_ratio=0.0, seed=3)
    P1 = s.K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = s.K @ np.hstack([s.R21, s.t21[:, None]])
    X = triangulate(P1, P2, s.x1, s.x2)
    np.testing.assert_allclose(X, s.points, atol=1e-6)


def test_triangulate_with_noise_stays_close_and_flags_infinite_points():
    s = two_view_scene(n=300, noise_px=0.5, outlier_ratio=0.0, seed=4)
    P1 = s.K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = s.K @ np.hstack([s.R21, s.t21[:, None]])
    X = triangulate(P1, P2, s.x1, s.x2)
    rel = np.linalg.norm(X - s.points, axis=1) / np.linalg.norm(s.points, axis=1)
    assert np.median(rel) < 0.02
    # Identical cameras: no parallax, every point at infinity or arbitrary -> still finite rows or inf,
    # but never an exception; shapes are preserved.
    assert triangulate(P1, P1, s.x1[:5], s.x1[:5]).shape == (5, 3)


def test_triangulate_rejects_bad_shapes():
    with pytest.raises(DegenerateGeometryError, match="3x4"):
        triangulate(np.eye(3), np.eye(3), np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(DegenerateGeometryError, match="equal shape"):
        triangulate(np.eye(3, 4), np.eye(3, 4), np.zeros((2, 2)), np.zeros((3, 2)))


def test_decompose_essential_contains_true_motion():
    rng = np.random.default_rng(5)
    T = random_pose(rng, angle=0.2)
    R, t = T[:3, :3], T[:3, 3] / np.linalg.norm(T[:3, 3])
    E = 3.7 * skew(t) @ R  # any scale
    R1, R2, tt = decompose_essential(E)
    for Rc in (R1, R2):
        np.testing.assert_allclose(np.linalg.det(Rc), 1.0, atol=1e-12)
    assert min(np.abs(R1 - R).max(), np.abs(R2 - R).max()) < 1e-9
    assert min(np.abs(tt - t).max(), np.abs(tt + t).max()) < 1e-9


def test_decompose_essential_rejects_zero():
    with pytest.raises(DegenerateGeometryError, match="zero"):
        decompose_essential(np.zeros((3, 3)))


def test_fundamental_from_poses_satisfies_epipolar_constraint():
    rng = np.random.default_rng(6)
    T1w = random_pose(rng, 0.1)
    T2w = random_pose(rng, 0.1)
    Xw = rng.uniform([-2, -2, 6], [2, 2, 10], size=(50, 3))
    x1 = project(K_TUM1, Xw @ T1w[:3, :3].T + T1w[:3, 3])
    x2 = project(K_TUM1, Xw @ T2w[:3, :3].T + T2w[:3, 3])
    F12 = fundamental_from_poses(T1w, T2w, K_TUM1)
    h1 = np.column_stack([x1, np.ones(50)])
    h2 = np.column_stack([x2, np.ones(50)])
    alg = np.einsum("ni,ij,nj->n", h1, F12, h2)
    assert np.abs(alg).max() / np.abs(F12).max() < 1e-6
    assert epipolar_line_distance_sq(F12, x1, x2).max() < 1e-12
    # a point moved 3 px off its line is 9 px^2 away
    x2_off = x2.copy()
    line = h1 @ F12
    nrm = line[:, :2] / np.linalg.norm(line[:, :2], axis=1, keepdims=True)
    x2_off += 3.0 * nrm
    np.testing.assert_allclose(epipolar_line_distance_sq(F12, x1, x2_off), 9.0, rtol=1e-6)


def test_fundamental_from_poses_rejects_pure_rotation():
    R = so3_exp([0.0, 0.2, 0.0])
    with pytest.raises(DegenerateGeometryError, match="optical centre"):
        fundamental_from_poses(np.eye(4), make_pose(R, [0, 0, 0]), K_TUM1)


def test_essential_from_fundamental_matches_skew_t_r():
    s = two_view_scene(n=10, seed=7)
    Kinv = np.linalg.inv(s.K)
    E = skew(s.t21) @ s.R21
    F = Kinv.T @ E @ Kinv
    np.testing.assert_allclose(essential_from_fundamental(F, s.K), E, atol=1e-10)
