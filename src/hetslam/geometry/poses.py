"""SE(3) helpers on 4x4 float64 matrices (T_cw convention of the core, see docs/architecture.md)."""

from __future__ import annotations

import numpy as np

from hetslam.errors import DegenerateGeometryError


def _as_pose(T: np.ndarray, name: str = "T") -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise DegenerateGeometryError(f"{name} must be a 4x4 pose matrix, got shape {T.shape}")
    return T


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 pose from a rotation (3,3) and a translation (3,)."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,):
        raise DegenerateGeometryError(f"make_pose needs R (3,3) and t (3,), got {R.shape} and {t.shape}")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform using R^T (exact for rotations, no general matrix inverse)."""
    T = _as_pose(T)
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]_x, so that skew(a) @ b == cross(a, b)."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: rotation vector (3,) -> rotation matrix."""
    w = np.asarray(w, dtype=np.float64).reshape(3)
    theta = np.linalg.norm(w)
    W = skew(w)
    if theta < 1e-10:
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + np.sin(theta) / theta * W + (1.0 - np.cos(theta)) / theta**2 * W @ W


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> rotation vector (3,), stable near 0 and pi."""
    R = np.asarray(R, dtype=np.float64)
    cos_theta = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    anti_norm = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    theta = np.arctan2(anti_norm / 2.0, cos_theta)  # better conditioned than arccos near 0 and pi
    if theta < 1e-8:
        return 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if np.pi - theta < 1e-5:
        # Near pi the antisymmetric part vanishes: the axis comes from the symmetric part,
        # (R + R^T)/2 = cos(theta) I + (1 - cos(theta)) a a^T, its sign from the antisymmetric part.
        B = ((R + R.T) / 2.0 - cos_theta * np.eye(3)) / (1.0 - cos_theta)
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / np.sqrt(B[k, k])
        axis /= np.linalg.norm(axis)
        anti = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
        if anti @ axis < 0:
            axis = -axis
        return theta * axis
    return theta / (2.0 * np.sin(theta)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def _left_jacobian(w: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(w)
    W = skew(w)
    if theta < 1e-10:
        return np.eye(3) + 0.5 * W + W @ W / 6.0
    return (np.eye(3) + (1.0 - np.cos(theta)) / theta**2 * W
            + (theta - np.sin(theta)) / theta**3 * W @ W)


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """Twist (6,) = (rho, phi) -> 4x4 pose. Translation part first, rotation part second."""
    xi = np.asarray(xi, dtype=np.float64).reshape(6)
    rho, phi = xi[:3], xi[3:]
    return make_pose(so3_exp(phi), _left_jacobian(phi) @ rho)


def se3_log(T: np.ndarray) -> np.ndarray:
    """4x4 pose -> twist (6,) = (rho, phi), inverse of se3_exp."""
    T = _as_pose(T)
    phi = so3_log(T[:3, :3])
    rho = np.linalg.solve(_left_jacobian(phi), T[:3, 3])
    return np.concatenate([rho, phi])


def scale_motion(T: np.ndarray, k: float) -> np.ndarray:
    """The rigid motion T applied k times, k real (exp(k log T)): a constant-velocity step over k
    frame intervals; k = 1 returns T itself, unchanged to the bit."""
    if k == 1:
        return _as_pose(T)
    return se3_exp(k * se3_log(T))


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation in degrees (geodesic distance to the identity)."""
    return float(np.degrees(np.linalg.norm(so3_log(R))))
