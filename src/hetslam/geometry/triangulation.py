"""Linear (DLT) triangulation of matched pixels, vectorized over all matches.

Follows ORB-SLAM2 Initializer::Triangulate (Hartley & Zisserman, 2nd ed., sec. 12.2): each view adds the
two rows x*P[2] - P[0] and y*P[2] - P[1] of A, and the point is the right singular vector of A with the
smallest singular value, dehomogenized.
"""

from __future__ import annotations

import numpy as np

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry.null_vectors import null_vectors_soa


def _check_inputs(P1, P2, x1, x2):
    P1 = np.asarray(P1, dtype=np.float64)
    P2 = np.asarray(P2, dtype=np.float64)
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    if P1.shape != (3, 4) or P2.shape != (3, 4):
        raise DegenerateGeometryError(f"triangulate needs 3x4 projection matrices, got {P1.shape} and {P2.shape}")
    if x1.ndim != 2 or x1.shape[1] != 2 or x1.shape != x2.shape:
        raise DegenerateGeometryError(f"triangulate needs x1, x2 of equal shape (N,2), got {x1.shape} and {x2.shape}")
    return P1, P2, x1, x2


def triangulate(P1: np.ndarray, P2: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Triangulate N matches seen by cameras P1, P2 (3x4, pixels) -> (N,3) points in P's world frame.

    Matches whose solution lies at infinity (homogeneous w == 0, e.g. zero parallax) come back as
    non-finite rows, exactly as ORB-SLAM2 then rejects them with isfinite(); callers must filter them.
    """
    P1, P2, x1, x2 = _check_inputs(P1, P2, x1, x2)
    n = len(x1)
    if n == 0:
        return np.zeros((0, 3))
    A = np.empty((n, 4, 4))
    A[:, 0] = x1[:, 0:1] * P1[2] - P1[0]
    A[:, 1] = x1[:, 1:2] * P1[2] - P1[1]
    A[:, 2] = x2[:, 0:1] * P2[2] - P2[0]
    A[:, 3] = x2[:, 1:2] * P2[2] - P2[1]
    _, _, vt = np.linalg.svd(A)
    X = vt[:, 3, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        return X[:, :3] / X[:, 3:4]


def triangulate_many(P1: np.ndarray, P2s: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """triangulate() of the same N matches for h second cameras at once: P1 (3,4), P2s (h,3,4) ->
    (h,N,3), non-finite rows where the point lies at infinity.

    The h*N DLT matrices are built with triangulate()'s very operations (the same A, bit for bit),
    then solved together by null_vectors_soa (batched QR + inverse iteration, np.linalg.svd for any
    matrix that does not converge): the points equal triangulate()'s up to rounding (~1e-12 relative
    on the initializer's scenes), at a fraction of the per-matrix SVD's cost."""
    P2s = np.asarray(P2s, dtype=np.float64)
    if P2s.ndim != 3 or P2s.shape[1:] != (3, 4):
        raise DegenerateGeometryError(f"triangulate_many needs P2s of shape (h,3,4), got {P2s.shape}")
    P1, _, x1, x2 = _check_inputs(P1, P2s[0] if len(P2s) else np.zeros((3, 4)), x1, x2)
    h, n = len(P2s), len(x1)
    if h == 0 or n == 0:
        return np.zeros((h, n, 3))
    S = np.empty((4, 4, h, n))  # S[i, j, k, m]: entry (i, j) of match m's A under camera k
    for j in range(4):
        S[0, j] = x1[:, 0] * P1[2, j] - P1[0, j]
        S[1, j] = x1[:, 1] * P1[2, j] - P1[1, j]
        S[2, j] = x2[:, 0] * P2s[:, 2, j, None] - P2s[:, 0, j, None]
        S[3, j] = x2[:, 1] * P2s[:, 2, j, None] - P2s[:, 1, j, None]
    V, _ = null_vectors_soa(S.reshape(4, 4, h * n))
    with np.errstate(divide="ignore", invalid="ignore"):
        X = V[:3] / V[3]
    return np.ascontiguousarray(X.reshape(3, h, n).transpose(1, 2, 0))
