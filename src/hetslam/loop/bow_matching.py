"""Descriptor matching restricted by the direct index (ORB-SLAM2 ORBmatcher::SearchByBoW).

Only features filed under the same vocabulary node (feature_vector, at level 2 of the tree by
default) are compared, which is what makes keyframe-to-keyframe matching cheap in loop closing and
relocalization.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from hetslam.features import hamming_matrix
from hetslam.features import rotation_consistent
from hetslam.vocab.errors import VocabularyError

TH_LOW = 50       # ORBmatcher::TH_LOW
NN_RATIO = 0.75   # ORBmatcher(0.75, true) in LoopClosing::ComputeSim3 and Tracking::Relocalization


def search_by_bow(desc1: np.ndarray, feat_vec1: Mapping[int, Sequence[int]], desc2: np.ndarray,
                  feat_vec2: Mapping[int, Sequence[int]], th: int = TH_LOW, nn_ratio: float = NN_RATIO,
                  angles1: np.ndarray | None = None, angles2: np.ndarray | None = None,
                  valid1: np.ndarray | None = None, valid2: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Matches (i1 (M,), i2 (M,)) between two feature sets, ascending in i1.

    For every node both feature vectors hold, each feature of set 1 (in ascending index order) takes
    the nearest not-yet-matched feature of set 2 under that node when the distance is below th and
    below nn_ratio x the second nearest (ORB-SLAM2 SearchByBoW(KeyFrame, KeyFrame)). valid1 / valid2
    (N,) bool restrict both sides (ORB-SLAM2: features with a map point). With angles1 and angles2
    (degrees) matches outside the three main bins of angle1 - angle2 are dropped (rotation check).
    """
    desc1 = _desc(desc1, "desc1")
    desc2 = _desc(desc2, "desc2")
    v1 = _mask(valid1, len(desc1), "valid1")
    v2 = _mask(valid2, len(desc2), "valid2")
    if (angles1 is None) != (angles2 is None):
        raise VocabularyError("search_by_bow: give both angles1 and angles2 for the rotation check, or neither")
    matched2 = np.zeros(len(desc2), bool)
    out1: list[int] = []
    out2: list[int] = []
    for node in sorted(feat_vec1.keys() & feat_vec2.keys()):
        g1 = np.asarray(feat_vec1[node], np.int64)
        g2 = np.asarray(feat_vec2[node], np.int64)
        g1 = g1[v1[g1]]
        g2 = g2[v2[g2]]
        if len(g1) == 0 or len(g2) == 0:
            continue
        dist = hamming_matrix(desc1[g1], desc2[g2])
        for r, i1 in enumerate(g1):
            d = np.where(matched2[g2], 256, dist[r])  # ORB-SLAM2 skips features of 2 already matched
            best = int(np.argmin(d))  # the first nearest, as the strict '<' update of ORB-SLAM2
            best_d = d[best]
            second_d = np.partition(d, 1)[1] if len(d) > 1 else 256  # equals best_d on a tie
            if best_d < th and best_d < nn_ratio * second_d:
                matched2[g2[best]] = True
                out1.append(int(i1))
                out2.append(int(g2[best]))
    i1 = np.asarray(out1, np.int64)
    i2 = np.asarray(out2, np.int64)
    if angles1 is not None and len(i1):
        a1 = np.asarray(angles1, np.float64)
        a2 = np.asarray(angles2, np.float64)
        if a1.shape != (len(desc1),) or a2.shape != (len(desc2),):
            raise VocabularyError(f"search_by_bow: angles1 {a1.shape} / angles2 {a2.shape} must match the descriptors "
                                  f"({len(desc1)}, {len(desc2)})")
        keep = rotation_consistent(a1[i1] - a2[i2])
        i1, i2 = i1[keep], i2[keep]
    order = np.argsort(i1, kind="stable")
    return i1[order], i2[order]


def _desc(d, name):
    d = np.asarray(d)
    if d.ndim != 2 or d.shape[1] != 32 or d.dtype != np.uint8:
        raise VocabularyError(f"search_by_bow: {name} must be (N,32) uint8, got {d.shape} {d.dtype}")
    return d


def _mask(m, n, name):
    if m is None:
        return np.ones(n, bool)
    m = np.asarray(m, bool)
    if m.shape != (n,):
        raise VocabularyError(f"search_by_bow: {name} must be ({n},) bool, got {m.shape}")
    return m
