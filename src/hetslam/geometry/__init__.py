"""Two-view and multi-view geometry: pure numpy functions (ORB-SLAM2 / Hartley-Zisserman)."""

from hetslam.geometry.epipolar import (
    decompose_essential,
    epipolar_line_distance_sq,
    essential_from_fundamental,
    fundamental_from_poses,
)
from hetslam.geometry.pnp import solve_pnp_ransac
from hetslam.geometry.poses import (
    invert_pose,
    make_pose,
    rotation_angle_deg,
    scale_motion,
    se3_exp,
    se3_log,
    skew,
    so3_exp,
    so3_log,
)
from hetslam.geometry.reconstruction import (
    Reconstruction,
    MotionScores,
    check_motions,
    check_rt,
    homography_motions,
    reconstruct_f,
    reconstruct_h,
)
from hetslam.geometry.sim3 import Sim3Ransac, sim3_horn, sim3_ransac
from hetslam.geometry.null_vectors import smallest_right_singular_vectors
from hetslam.geometry.triangulation import triangulate, triangulate_many

__all__ = [
    "MotionScores", "Reconstruction", "Sim3Ransac", "check_motions", "check_rt", "decompose_essential",
    "epipolar_line_distance_sq", "essential_from_fundamental", "fundamental_from_poses", "homography_motions",
    "invert_pose", "make_pose", "reconstruct_f", "reconstruct_h", "rotation_angle_deg", "scale_motion",
    "se3_exp", "se3_log",
    "skew", "so3_exp", "so3_log", "sim3_horn", "sim3_ransac", "smallest_right_singular_vectors",
    "solve_pnp_ransac", "triangulate", "triangulate_many",
]
