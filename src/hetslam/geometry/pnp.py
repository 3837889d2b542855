"""Camera pose from 3D-2D matches: EPnP inside RANSAC (OpenCV), used for relocalization.

ORB-SLAM2 uses its own PnPsolver (EPnP, Lepetit et al. IJCV 2009, inside RANSAC with per-level
thresholds); cv2.solvePnPRansac with SOLVEPNP_EPNP is the same model and sampling scheme.
"""

from __future__ import annotations

import cv2
import numpy as np

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry.poses import make_pose


def solve_pnp_ransac(points_w, uv, K, reproj_error_px: float = 5.991 ** 0.5, iterations: int = 300,
                     confidence: float = 0.99, min_inliers: int = 10, seed: int = 0, refine: bool = True):
    """World points (N,3) and their undistorted pixels (N,2) -> (T_cw 4x4, inliers (N,) bool).

    reproj_error_px is the RANSAC inlier radius in pixels. With refine=True the pose is polished on the
    inliers by Levenberg-Marquardt (cv2.solvePnPRefineLM). Raises DegenerateGeometryError for fewer than
    4 matches, for a failed RANSAC, or for fewer than min_inliers inliers.
    """
    P = np.ascontiguousarray(np.asarray(points_w, dtype=np.float64))
    x = np.ascontiguousarray(np.asarray(uv, dtype=np.float64))
    if P.ndim != 2 or P.shape[1] != 3 or x.shape != (len(P), 2):
        raise DegenerateGeometryError(f"solve_pnp_ransac needs points_w (N,3) and uv (N,2), got {P.shape} and {x.shape}")
    if len(P) < 4:
        raise DegenerateGeometryError(f"PnP needs at least 4 matches, got {len(P)}")
    K = np.asarray(K, dtype=np.float64)
    cv2.setRNGSeed(int(seed))  # cv2's RANSAC draws from cv::theRNG; seed it for reproducible runs
    ok, rvec, tvec, idx = cv2.solvePnPRansac(
        P, x, K, None, iterationsCount=int(iterations), reprojectionError=float(reproj_error_px),
        confidence=float(confidence), flags=cv2.SOLVEPNP_EPNP)
    if not ok or idx is None:
        raise DegenerateGeometryError(f"PnP RANSAC found no pose for {len(P)} matches")
    inliers = np.zeros(len(P), dtype=bool)
    inliers[idx.reshape(-1)] = True
    if inliers.sum() < min_inliers:
        raise DegenerateGeometryError(f"PnP RANSAC found only {int(inliers.sum())} inliers (< {min_inliers})")
    if refine:
        rvec, tvec = cv2.solvePnPRefineLM(P[inliers], x[inliers], K, None, rvec, tvec)
        # Re-evaluate the inlier set at the refined pose.
        proj, _ = cv2.projectPoints(P, rvec, tvec, K, None)
        err = np.linalg.norm(proj.reshape(-1, 2) - x, axis=1)
        R, _ = cv2.Rodrigues(rvec)
        depth = P @ R[2] + tvec.reshape(-1)[2]
        inliers = (err < reproj_error_px) & (depth > 0)
    R, _ = cv2.Rodrigues(rvec)
    return make_pose(R, tvec.reshape(3)), inliers
