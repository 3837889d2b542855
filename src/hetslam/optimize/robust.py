"""Constants and the vectorized Huber reformulation shared by the optimizers."""

from __future__ import annotations

import numpy as np

# chi2 of 2 dof at 95 %: ORB-SLAM2's outlier threshold for monocular observations; its Huber delta is
# sqrt(5.991) applied to the whitened (Mahalanobis) reprojection error.
CHI2_MONO = 5.991
HUBER_DELTA = float(np.sqrt(CHI2_MONO))


def huber_residuals(e: np.ndarray, J: tuple[np.ndarray, np.ndarray] | None, delta: float = HUBER_DELTA):
    """Turn whitened 2D residuals e (M,2) with Jacobian rows J = (Ju (M,6), Jv (M,6)) into residuals r with
    |r_i|^2 = 2 rho(|e_i|) and their Jacobian rows.

    rho is Huber's loss (|e|^2/2 inside delta, delta |e| - delta^2/2 outside), so 0.5 sum |r|^2 is exactly
    the robust cost that GTSAM's Huber noise model (and g2o's RobustKernelHuber) minimise; the Jacobian is
    the exact derivative of r, keeping Levenberg-Marquardt's error and linearization consistent.
    Outside delta: r = f(n) u with n = |e|, u = e/n, f = sqrt(2 delta n - delta^2), and
    dr/de = f'(n) u u^T + f(n)/n (I - u u^T), f' = delta / f. J may be None (error only).
    The u and v rows are kept as separate contiguous (M,6) arrays: strided (M,2,6) arithmetic in numpy
    costs several times more.
    """
    n = np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1])
    big = n > delta
    if not big.any():
        return e, J
    # Evaluated for every row without fancy indexing: rows inside delta get f = n, so scale 1, dr/de = I.
    nb = np.where(big, n, 1.0)
    f = np.where(big, np.sqrt(np.maximum(2.0 * delta * nb - delta * delta, 0.0)), nb)
    tangential = f / nb
    r = e * tangential[:, None]
    if J is None:
        return r, None
    Ju, Jv = J
    radial = np.where(big, delta / f, 1.0)
    u0 = e[:, 0] / nb
    u1 = e[:, 1] / nb
    uJ = u0[:, None] * Ju + u1[:, None] * Jv  # u^T J, (M,6)
    c = radial - tangential
    tcol = tangential[:, None]
    return r, (tcol * Ju + (c * u0)[:, None] * uJ, tcol * Jv + (c * u1)[:, None] * uJ)
