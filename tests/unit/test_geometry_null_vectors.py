"""The batched smallest-singular-vector solve (geometry/null_vectors.py) and the batched DLT built on it
(triangulate_many, check_motions) against the per-matrix SVD they replace in the map initializer."""

import numpy as np
import pytest

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry import check_motions, check_rt, homography_motions, skew
from hetslam.geometry.null_vectors import null_vectors_soa, smallest_right_singular_vectors
from geometry_scenes import two_view_scene
from hetslam.geometry.triangulation import triangulate, triangulate_many


def svd_null(A):
    return np.linalg.svd(A)[2][:, 3, :]


def same_up_to_sign(V, W):
    s = np.sign(np.sum(V * W, axis=1))[:, None]
    return np.abs(V - s * W).max()


def test_random_matrices_match_the_svd():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(500, 4, 4)) * rng.uniform(0.01, 100.0, size=(500, 1, 1))
    V = smallest_right_singular_vectors(A)
    assert V.shape == (500, 4)
    np.testing.assert_allclose(np.linalg.norm(V, axis=1), 1.0, atol=1e-14)
    # random matrices have s4/s3 up to ~1: some need many steps or the SVD; all end as the SVD's vector
    assert same_up_to_sign(V, svd_null(A)) < 1e-9


def test_nearly_singular_matrices_converge_without_the_svd_fallback():
    rng = np.random.default_rng(1)
    U, _ = np.linalg.qr(rng.normal(size=(300, 4, 4)))
    W, _ = np.linalg.qr(rng.normal(size=(300, 4, 4)))
    s = np.column_stack([np.full(300, 900.0), np.full(300, 500.0), np.full(300, 80.0), rng.uniform(0, 1.0, 300)])
    A = U * s[:, None, :] @ W.transpose(0, 2, 1)  # A = U diag(s) W^T: s4 / s3 <= 1/80, as in DLT matrices
    V, svd_idx = null_vectors_soa(np.ascontiguousarray(A.transpose(1, 2, 0)))
    assert len(svd_idx) == 0
    assert same_up_to_sign(V.T, W[:, :, 3]) < 1e-12


def test_repeated_smallest_singular_values_and_zero_pivots_fall_back_to_the_svd_exactly():
    rng = np.random.default_rng(2)
    U, _ = np.linalg.qr(rng.normal(size=(20, 4, 4)))
    W, _ = np.linalg.qr(rng.normal(size=(20, 4, 4)))
    A = U * np.array([3.0, 2.0, 1.0, 1.0]) @ W.transpose(0, 2, 1)  # a 2-D space of smallest singular vectors
    A[10:, :, 0] = 0.0  # and a zero column: a zero pivot in the QR
    V, svd_idx = null_vectors_soa(np.ascontiguousarray(A.transpose(1, 2, 0)))
    assert np.array_equal(svd_idx, np.arange(20))
    assert np.array_equal(V.T, svd_null(A))  # LAPACK's own choice, bit for bit


def test_bad_shapes_are_rejected():
    with pytest.raises(DegenerateGeometryError, match=r"\(M, 4, 4\)"):
        smallest_right_singular_vectors(np.zeros((3, 3, 3)))
    with pytest.raises(DegenerateGeometryError, match=r"P2s of shape \(h,3,4\)"):
        triangulate_many(np.zeros((3, 4)), np.zeros((3, 4)), np.zeros((5, 2)), np.zeros((5, 2)))


def test_triangulate_many_equals_triangulate_for_every_camera():
    s = two_view_scene(n=400, planar=False, noise_px=0.5, outlier_ratio=0.2, seed=3)
    P1 = s.K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    Kinv = np.linalg.inv(s.K)
    H = s.K @ (s.R21 + np.outer(s.t21, [0.0, 0.0, 1.0]) / 4.0) @ Kinv
    P2s = np.stack([s.K @ np.hstack([R, t[:, None]]) for R, t, _ in homography_motions(H, s.K)])
    X = triangulate_many(P1, P2s, s.x1, s.x2)
    assert X.shape == (8, 400, 3)
    for k in range(8):
        ref = triangulate(P1, P2s[k], s.x1, s.x2)
        rel = np.linalg.norm(X[k] - ref, axis=1) / np.linalg.norm(ref, axis=1)
        assert rel.max() < 1e-9, (k, rel.max())


def test_triangulate_many_keeps_points_at_infinity_non_finite():
    s = two_view_scene(n=50, noise_px=0.5, outlier_ratio=0.0, seed=4)
    K = s.K
    x1, x2 = s.x1.copy(), s.x2.copy()
    x1[:5] = x2[:5] = K[:2, 2]  # the optical axis in both views, camera 2 moved sideways: w = 0 exactly
    P1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = K @ np.hstack([np.eye(3), [[1.0], [0.0], [0.0]]])
    ref = triangulate(P1, P2, x1, x2)
    X = triangulate_many(P1, P2[None], x1, x2)[0]
    assert not np.isfinite(ref[:5]).all(axis=1).any() and np.isfinite(ref[5:]).all()
    assert np.array_equal(np.isfinite(X), np.isfinite(ref))


def test_check_motions_equals_check_rt_per_hypothesis():
    s = two_view_scene(n=500, planar=False, noise_px=0.8, outlier_ratio=0.2, seed=5)
    Kinv = np.linalg.inv(s.K)
    from hetslam.geometry import decompose_essential, essential_from_fundamental

    R1, R2, t = decompose_essential(essential_from_fundamental(Kinv.T @ skew(s.t21) @ s.R21 @ Kinv, s.K))
    Rs, ts = np.stack([R1, R2, R1, R2]), np.stack([t, t, -t, -t])
    inl = ~s.outlier
    scores = check_motions(Rs, ts, s.x1, s.x2, inl, s.K)
    assert scores.n_good.max() > 300 and sorted(scores.n_good)[-2] < 50
    for k in range(4):
        n_good, pts, good, par = check_rt(Rs[k], ts[k], s.x1, s.x2, inl, s.K)
        assert scores.outcome(k, 500)[0] == n_good and np.array_equal(scores.outcome(k, 500)[2], good)
        np.testing.assert_array_equal(np.isnan(scores.outcome(k, 500)[1]), np.isnan(pts))
        assert scores.parallax_deg[k] == par
