"""ORB-SLAM2's monocular map initializer (Initializer::Initialize): RANSAC for H and F as an accel job,
model choice by RH = SH / (SH + SF) > 0.40, then motion and structure from the chosen model."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hetslam.accel import RansacJob, RansacResult
from hetslam.accel import run_job as run_job_in_process
from hetslam.errors import DegenerateGeometryError
from hetslam.geometry.reconstruction import reconstruct_f, reconstruct_h

# Tracking::MonocularInitialization gives up below 100 matches before building an initializer.
MIN_MATCHES = 100


@dataclass(frozen=True)
class InitResult:
    """Outcome of initialize(). R21, t21 (|t21| = 1) take frame-1 points to frame 2; points are in
    frame-1 coordinates (NaN where triangulated is False). On failure ok is False and reason says why
    in words fit for a user; R21/t21 may then hold the rejected best hypothesis (or be None)."""

    ok: bool
    reason: str
    model: str | None              # "H" | "F", None when RANSAC did not run
    R21: np.ndarray | None
    t21: np.ndarray | None
    points: np.ndarray             # (N,3)
    triangulated: np.ndarray       # (N,) bool
    ransac: RansacResult | None
    parallax_deg: float = 0.0
    n_triangulated: int = 0


def _failure(reason, n, model=None, ransac=None):
    return InitResult(False, reason, model, None, None, np.full((n, 3), np.nan), np.zeros(n, bool), ransac)


def initialize(x1, x2, K, sigma: float = 1.0, iterations: int = 200, seed: int | None = 0, backend: str = "numpy",
               sample_sets=None, min_parallax_deg: float = 1.0, min_triangulated: int = 50,
               min_matches: int = MIN_MATCHES, device: str | None = None, run_job=None) -> InitResult:
    """Initialize a monocular map from matches x1 (reference frame) <-> x2 (current frame), (N,2) each,
    undistorted pixels, with camera matrix K.

    sample_sets (iterations, 8) override seed, as in RansacJob. run_job: a callable with the signature
    of hetslam.accel.run_job, used instead of it (a WorkerPool sends the job to a worker). A scene that
    cannot initialize gives ok=False with a reason; malformed arrays raise DegenerateGeometryError, and
    a job the accel backend rejects (degenerate points, unavailable device) raises
    hetslam.accel.AccelJobError.
    """
    x1 = np.asarray(x1, dtype=np.float64)
    x2 = np.asarray(x2, dtype=np.float64)
    if x1.ndim != 2 or x1.shape[1] != 2 or x1.shape != x2.shape:
        raise DegenerateGeometryError(f"initialize needs x1, x2 of equal shape (N,2), got {x1.shape} and {x2.shape}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise DegenerateGeometryError(f"initialize needs a 3x3 camera matrix K, got shape {K.shape}")
    n = len(x1)
    if n < max(min_matches, 8):
        return _failure(f"too few matches ({n} < {max(min_matches, 8)})", n)

    job = RansacJob(x1, x2, iterations=iterations, sigma=sigma, sample_sets=sample_sets,
                    seed=None if sample_sets is not None else seed)
    ransac = (run_job or run_job_in_process)(job, backend=backend, device=device)
    model = ransac.model
    if model == "H":
        if ransac.best_iter_h < 0:
            return _failure("no homography hypothesis had any inlier", n, model, ransac)
        rec = reconstruct_h(ransac.H21, ransac.inliers_h, x1, x2, K, sigma, min_parallax_deg, min_triangulated)
    else:
        if ransac.best_iter_f < 0:
            return _failure("no fundamental-matrix hypothesis had any inlier", n, model, ransac)
        rec = reconstruct_f(ransac.F21, ransac.inliers_f, x1, x2, K, sigma, min_parallax_deg, min_triangulated)
    return InitResult(rec.ok, rec.reason, model, rec.R21, rec.t21, rec.points, rec.triangulated, ransac,
                      rec.parallax_deg, int(rec.triangulated.sum()))
