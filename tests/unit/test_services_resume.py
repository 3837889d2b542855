"""services/resume.py: the motion prior a resumed run's first relocalization gets."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from hetslam.services.resume import velocity_prior


class _KF:
    def __init__(self, frame_index, T_cw):
        self.frame_index, self.T_cw = frame_index, T_cw


class _Map:
    def __init__(self, kfs):
        self.keyframes = {i: kf for i, kf in enumerate(kfs)}


def _pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_the_prior_is_the_per_frame_motion_from_the_newest_earlier_keyframe():
    step = _pose([0.0, 0.02, 0.001], [0.01, 0.0, -0.25])
    kf_pose = _pose([0.1, -0.2, 0.05], [1.0, 2.0, 3.0])
    frame_pose = step @ step @ step @ kf_pose  # three frames after the keyframe
    the_map = _Map([_KF(2, _pose([0, 0, 0], [0, 0, 0])), _KF(7, kf_pose), _KF(10, frame_pose)])  # 10: not earlier
    v = velocity_prior(frame_pose, the_map, 10)
    np.testing.assert_allclose(v, step, atol=1e-9)
    np.testing.assert_allclose(velocity_prior(step @ kf_pose, the_map, 8), step, atol=1e-12)  # gap 1: the step itself
    assert velocity_prior(frame_pose, the_map, 2) is None  # no earlier keyframe
