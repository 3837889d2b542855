"""Essential / fundamental matrices: conversion, decomposition, and F between two known poses."""

from __future__ import annotations

import numpy as np

from hetslam.errors import DegenerateGeometryError
from hetslam.geometry.poses import skew


def _check_3x3(M, name):
    M = np.asarray(M, dtype=np.float64)
    if M.shape != (3, 3):
        raise DegenerateGeometryError(f"{name} must be 3x3, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise DegenerateGeometryError(f"{name} has non-finite entries")
    return M


def essential_from_fundamental(F21: np.ndarray, K: np.ndarray) -> np.ndarray:
    """E21 = K^T F21 K (Hartley & Zisserman eq. 9.12; ORB-SLAM2 ReconstructF), same camera for both views."""
    F21 = _check_3x3(F21, "F21")
    K = _check_3x3(K, "K")
    return K.T @ F21 @ K


def decompose_essential(E: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """E -> (R1, R2, t): the four motions (R1, t), (R2, t), (R1, -t), (R2, -t); |t| = 1.

    As ORB-SLAM2 Initializer::DecomposeE (H&Z result 9.19): E = U diag(1,1,0) V^T, t = U[:,2],
    R1 = U W V^T, R2 = U W^T V^T with W a 90 deg rotation about z, each flipped to det +1.
    """
    E = _check_3x3(E, "E")
    if np.linalg.norm(E) < 1e-12:
        raise DegenerateGeometryError("essential matrix is zero; no motion can be recovered")
    U, _, Vt = np.linalg.svd(E)
    t = U[:, 2] / np.linalg.norm(U[:, 2])
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    R1 = U @ W @ Vt
    if np.linalg.det(R1) < 0:
        R1 = -R1
    R2 = U @ W.T @ Vt
    if np.linalg.det(R2) < 0:
        R2 = -R2
    return R1, R2, t


def fundamental_from_poses(T1w: np.ndarray, T2w: np.ndarray, K: np.ndarray) -> np.ndarray:
    """F12 between two keyframes with known poses T_cw, as ORB-SLAM2 LocalMapping::ComputeF12.

    The result satisfies x1^T F12 x2 = 0 for homogeneous pixels x1 in keyframe 1 and x2 in keyframe 2
    (F12 = K^-T [t12]_x R12 K^-1 with R12 = R1w R2w^T, t12 = t1w - R12 t2w).
    """
    T1w = np.asarray(T1w, dtype=np.float64)
    T2w = np.asarray(T2w, dtype=np.float64)
    if T1w.shape != (4, 4) or T2w.shape != (4, 4):
        raise DegenerateGeometryError(f"fundamental_from_poses needs 4x4 poses, got {T1w.shape} and {T2w.shape}")
    K = _check_3x3(K, "K")
    R1w, t1w = T1w[:3, :3], T1w[:3, 3]
    R2w, t2w = T2w[:3, :3], T2w[:3, 3]
    R12 = R1w @ R2w.T
    t12 = t1w - R12 @ t2w
    if np.linalg.norm(t12) < 1e-12:
        raise DegenerateGeometryError("the two poses share one optical centre: no epipolar geometry (pure rotation)")
    Kinv = np.linalg.inv(K)
    return Kinv.T @ skew(t12) @ R12 @ Kinv


def epipolar_line_distance_sq(F12: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Squared pixel distance of x2 (N,2) to the epipolar lines x1^T F12 in image 2 (ORB-SLAM2
    ORBmatcher::CheckDistEpipolarLine, before its 3.84 * sigma^2 test). Degenerate lines give +inf."""
    F12 = _check_3x3(F12, "F12")
    x1 = np.asarray(x1, dtype=np.float64).reshape(-1, 2)
    x2 = np.asarray(x2, dtype=np.float64).reshape(-1, 2)
    if x1.shape != x2.shape:
        raise DegenerateGeometryError(f"x1 and x2 must have equal shapes, got {x1.shape} and {x2.shape}")
    h1 = np.column_stack([x1, np.ones(len(x1))])
    lines = h1 @ F12  # rows (a, b, c) of the lines in image 2
    num = lines[:, 0] * x2[:, 0] + lines[:, 1] * x2[:, 1] + lines[:, 2]
    den = lines[:, 0] ** 2 + lines[:, 1] ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        d2 = num * num / den
    d2[den == 0] = np.inf
    return d2
