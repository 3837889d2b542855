"""Response bodies in files' formats: trajectories (via hetslam.io.trajectory's line writer, so a
REST download equals a file the in-process run writes); map points as PLY come from hetslam.io.ply."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from hetslam.io.trajectory import EUROC_HEADER, format_line

TEXT_FORMATS = ("tum", "kitti", "euroc")


def trajectory_text(fmt: str, stamps, poses) -> str:
    lines = [EUROC_HEADER] if fmt == "euroc" else []
    lines += [format_line(fmt, float(s), T) for s, T in zip(stamps, poses)]
    return "".join(line + "\n" for line in lines)


def pose_json(T: np.ndarray) -> dict:
    qx, qy, qz, qw = Rotation.from_matrix(T[:3, :3]).as_quat()
    return {"T_wc": T.tolist(), "t": T[:3, 3].tolist(), "q_xyzw": [qx, qy, qz, qw]}
