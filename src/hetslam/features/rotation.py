"""Rotation-consistency filter of ORB-SLAM2's ORBmatcher (rotation histogram + ComputeThreeMaxima).

Matches of a rigidly moving camera share one in-plane rotation, so the difference of the two
keypoints' angles of good matches piles up in a few histogram bins; matches outside the three
fullest bins are dropped, and the second and third bins only count when they hold at least a tenth
of the fullest.

ORB-SLAM2 as shipped computes bin = round(rot * (1/HISTO_LENGTH)) with rot in degrees, i.e. bins
30 degrees wide (13 of them, 0..12; rot in [345,360) lands in bin 12, not 0) although it allocates
HISTO_LENGTH = 30. orbslam2_bins=True reproduces that; False uses the intended 30 bins of 12 deg.
"""

from __future__ import annotations

import numpy as np

HISTO_LENGTH = 30


def rotation_bins(angle_diff_deg: np.ndarray, orbslam2_bins: bool = True) -> np.ndarray:
    rot = np.mod(np.asarray(angle_diff_deg, np.float64), 360.0)  # ORB-SLAM2: if (rot < 0) rot += 360
    scale = 1.0 / HISTO_LENGTH if orbslam2_bins else HISTO_LENGTH / 360.0
    b = np.floor(rot * scale + 0.5).astype(np.int64)  # C round() of a non-negative number
    return np.where(b >= HISTO_LENGTH, 0, b)


def three_maxima(counts: np.ndarray) -> list[int]:
    """Bins kept by ORB-SLAM2's ComputeThreeMaxima: the three fullest (earliest bin on ties), the
    second and third only if they hold >= 0.1 of the fullest; empty bins are never kept."""
    order = np.argsort(-counts, kind="stable")[:3]
    top = [int(i) for i in order if counts[i] > 0]
    if not top:
        return []
    m1 = counts[top[0]]
    if len(top) > 1 and counts[top[1]] < 0.1 * m1:
        return top[:1]
    if len(top) > 2 and counts[top[2]] < 0.1 * m1:
        return top[:2]
    return top


def rotation_consistent(angle_diff_deg: np.ndarray, orbslam2_bins: bool = True) -> np.ndarray:
    """(K,) bool: which matches (given by angle1 - angle2 in degrees) lie in the kept bins."""
    angle_diff_deg = np.asarray(angle_diff_deg, np.float64)
    if angle_diff_deg.size == 0:
        return np.zeros(0, bool)
    bins = rotation_bins(angle_diff_deg, orbslam2_bins)
    counts = np.bincount(bins, minlength=HISTO_LENGTH)
    kept = np.zeros(len(counts), bool)  # a bin lookup: np.isin costs more than the whole histogram here
    kept[three_maxima(counts)] = True
    return kept[bins]
