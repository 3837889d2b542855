"""The right singular vector of the smallest singular value of many 4x4 matrices at once.

This is the DLT triangulation's solve (ORB-SLAM2 Initializer::Triangulate: the last row of V^T of
cv::SVD(A)). np.linalg.svd on a stack of (M, 4, 4) calls LAPACK once per matrix (~6 us each here), which
made the map initializer's 8 + 4 motion hypotheses x ~1000 matches cost tens of ms. The same vector
comes out of array code over all M matrices together ("structure of arrays": every entry A[i, j] is
one length-M vector, so each step is a few numpy operations on M numbers):

1. Householder QR, A = Q R. Q is orthogonal, so A and R have the same right singular vectors; the
   factorization is backward stable (R is exactly that of A + dA, |dA| ~ eps |A|), as an SVD is.
2. Inverse iteration on R^T R with two triangular solves per step, z <- R^-1 R^-T z, starting from
   R^-1 e4. Each step shrinks the other singular directions by (s4 / s3)^2 (s3, s4 the two smallest
   singular values); the solves are backward stable with respect to R, so the vector is accurate to
   ~eps |A| / (s3 - s4), as the SVD's own is. No A^T A is formed (that would square the condition).
3. A matrix counts as converged when its unit iterate stopped moving: the last step was both below
   1e-13 and at most a tenth of the step before (so the error left is below ~0.1 of the last step),
   or it is at rounding level (<= 4 eps). Every matrix that has not converged after MAX_STEPS steps,
   or met a zero pivot (non-finite iterates), is solved by np.linalg.svd, so the answer is always the
   SVD's up to rounding: scenes with repeated smallest singular values (a 2-D null space, where any
   vector of it is a solution) get exactly LAPACK's choice.

On the initializer's scenes (bench scene, KITTI 07) the batched vectors dehomogenize to the SVD's
points within ~1e-12 relative, after 3-5 steps (s4 / s3 is below 0.03 there).
"""

from __future__ import annotations

import numpy as np

from hetslam.errors import DegenerateGeometryError

MAX_STEPS = 12  # inverse-iteration steps before the remaining matrices go to np.linalg.svd
STEP_TOL = 1e-13  # a step of the unit iterate this small (max-norm), and shrinking 10x, is converged
ROUNDING_TOL = 4 * np.finfo(np.float64).eps  # a step this small is rounding noise: converged


def _householder_r(S: np.ndarray) -> list[list[np.ndarray]]:
    """S (4, 4, M): the R of the QR factorization of each S[:, :, m], as r[i][j] (M,) vectors (i <= j).

    Householder reflections (Golub & Van Loan, alg. 5.2.1), the reflector's sign chosen against
    the pivot (no cancellation). A zero column gives a 0/0: NaN entries, caught by the caller."""
    a = [[S[i, j] for j in range(4)] for i in range(4)]
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            x = [a[i][k] for i in range(k, 4)]
            nrm = np.sqrt(sum(xi * xi for xi in x))
            alpha = -np.copysign(nrm, x[0])
            v = [x[0] - alpha] + x[1:]
            beta = 2.0 / sum(vi * vi for vi in v)
            for j in range(k + 1, 4):
                s = sum(vi * a[k + i][j] for i, vi in enumerate(v)) * beta
                for i, vi in enumerate(v):
                    a[k + i][j] = a[k + i][j] - s * vi
            a[k][k] = alpha
    return a


def _solve_rt(r, v):
    """y with R^T y = v (forward substitution)."""
    y0 = v[0] / r[0][0]
    y1 = (v[1] - r[0][1] * y0) / r[1][1]
    y2 = (v[2] - r[0][2] * y0 - r[1][2] * y1) / r[2][2]
    y3 = (v[3] - r[0][3] * y0 - r[1][3] * y1 - r[2][3] * y2) / r[3][3]
    return y0, y1, y2, y3


def _solve_r(r, y):
    """z with R z = y (back substitution)."""
    z3 = y[3] / r[3][3]
    z2 = (y[2] - r[2][3] * z3) / r[2][2]
    z1 = (y[1] - r[1][2] * z2 - r[1][3] * z3) / r[1][1]
    z0 = (y[0] - r[0][1] * z1 - r[0][2] * z2 - r[0][3] * z3) / r[0][0]
    return z0, z1, z2, z3


def _unit(z) -> np.ndarray:
    z = np.array(z)
    return z / np.sqrt(np.sum(z * z, axis=0))


def null_vectors_soa(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """S (4, 4, M), S[i, j] the entries (i, j) of M matrices -> (V (4, M) unit vectors, each the right
    singular vector of its matrix's smallest singular value, sign arbitrary; svd_idx: the indices
    that were solved by np.linalg.svd instead). See the module docstring for the method and its accuracy."""
    S = np.asarray(S, dtype=np.float64)
    if S.ndim != 3 or S.shape[:2] != (4, 4):
        raise DegenerateGeometryError(f"null_vectors_soa needs a (4, 4, M) array, got shape {S.shape}")
    m = S.shape[2]
    if m == 0:
        return np.zeros((4, 0)), np.zeros(0, dtype=np.int64)
    out = np.empty((4, m))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r = _householder_r(S)
        zero, one = np.zeros(m), np.ones(m)
        z = _unit(_solve_r(r, (zero, zero, zero, one)))
        step_before = np.full(m, np.inf)
        active = np.arange(m)  # the matrices still iterating; r, z and step_before hold only theirs
        for _ in range(MAX_STEPS):
            z_new = _unit(_solve_r(r, _solve_rt(r, z)))
            step = np.max(np.abs(z_new - z), axis=0)
            now = ((step <= STEP_TOL) & (step <= 0.1 * step_before)) | (step <= ROUNDING_TOL)
            z, step_before = z_new, step
            if now.any():  # converged vectors are final; the others go on, on smaller arrays
                out[:, active[now]] = z[:, now]
                keep = ~now
                active, z, step_before = active[keep], z[:, keep], step_before[keep]
                r = [[rij[keep] if i <= j else None for j, rij in enumerate(row)] for i, row in enumerate(r)]
                if not len(active):
                    break
    svd_idx = active
    if len(svd_idx):
        _, _, vt = np.linalg.svd(S[:, :, svd_idx].transpose(2, 0, 1))
        out[:, svd_idx] = vt[:, 3, :].T
    return out, svd_idx


def smallest_right_singular_vectors(A: np.ndarray) -> np.ndarray:
    """A (M, 4, 4) -> (M, 4): for each matrix the unit right singular vector of its smallest singular
    value (what np.linalg.svd(A)[2][:, 3, :] gives, up to sign and rounding), batched."""
    A = np.asarray(A, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (4, 4):
        raise DegenerateGeometryError(f"smallest_right_singular_vectors needs an (M, 4, 4) array, got shape {A.shape}")
    return null_vectors_soa(np.ascontiguousarray(A.transpose(1, 2, 0)))[0].T
