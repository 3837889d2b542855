"""256-bit rBRIEF descriptors of keypoints with given angles, via OpenCV's ORB descriptor.

cv2.ORB.compute with provided keypoints keeps their angle (it computes orientation only when it
detects), smooths the image with a 7x7 Gaussian of sigma 2 (BORDER_REFLECT_101) as ORB-SLAM2 does,
and samples the same learned 256-pair pattern ORB-SLAM2 ships. It drops keypoints within
edgeThreshold of the border, so we check that what comes back is what went in, point by point.
"""

from __future__ import annotations

import cv2
import numpy as np

from hetslam.features.errors import FeatureError
from hetslam.features.fast_cells import EDGE_THRESHOLD
from hetslam.features.keypoints import DESCRIPTOR_BYTES
from hetslam.features.orientation import PATCH_SIZE


def make_descriptor_engine() -> cv2.ORB:
    """An ORB object used only for compute() on one level image at a time."""
    return cv2.ORB_create(nfeatures=1, scaleFactor=1.2, nlevels=1, edgeThreshold=EDGE_THRESHOLD, firstLevel=0,
                          WTA_K=2, patchSize=PATCH_SIZE)


def rbrief_descriptors(engine: cv2.ORB, level_image: np.ndarray, x: np.ndarray, y: np.ndarray,
                       angle_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Descriptors (N,32) uint8 of the points (x, y) (level-image pixels) with their angles, and a
    (N,) bool mask of the points that got one (all of them unless a point is within EDGE_THRESHOLD of
    the border)."""
    n = len(x)
    desc = np.zeros((n, DESCRIPTOR_BYTES), np.uint8)
    if n == 0:
        return desc, np.zeros(0, bool)
    pts = np.stack([x, y], axis=1).astype(np.float32)
    kps = cv2.KeyPoint_convert(pts, float(PATCH_SIZE))
    for kp, a in zip(kps, np.asarray(angle_deg, np.float64).tolist()):
        kp.angle = a
    out_kps, out_desc = engine.compute(level_image, kps)
    if out_desc is None or len(out_kps) == 0:
        return desc, np.zeros(n, bool)
    out_pts = cv2.KeyPoint_convert(out_kps)
    if len(out_kps) == n and np.array_equal(out_pts, pts):
        return out_desc, np.ones(n, bool)
    # Some points were dropped: match the survivors back by their (unique) integer position.
    h, w = level_image.shape
    key_in = pts[:, 1].astype(np.int64) * w + pts[:, 0].astype(np.int64)
    key_out = np.rint(out_pts[:, 1]).astype(np.int64) * w + np.rint(out_pts[:, 0]).astype(np.int64)
    order = np.argsort(key_in, kind="stable")
    pos = np.searchsorted(key_in[order], key_out)
    pos = np.minimum(pos, n - 1)
    if not np.array_equal(key_in[order][pos], key_out):
        raise FeatureError("cv2.ORB.compute returned keypoints that were not given to it")
    idx = order[pos]
    desc[idx] = out_desc
    got = np.zeros(n, bool)
    got[idx] = True
    return desc, got
