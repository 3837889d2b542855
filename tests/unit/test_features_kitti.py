"""ORB extraction and initialization matching on two real KITTI frames (seq 07, frames 0 and 1)."""

import cv2
import numpy as np
import pytest

from hetslam.features import ORBExtractor, search_by_projection, search_for_initialization


@pytest.fixture(scope="module")
def frames(kitti07):
    ex = ORBExtractor(2000, 1.2, 8, 20, 7)  # ORB-SLAM2's KITTI settings
    imgs = [cv2.imread(str(kitti07 / "rgb" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) for i in (0, 1)]
    return ex, imgs, [ex.extract(im) for im in imgs]


def test_about_2000_features_spread_over_the_image(frames):
    ex, imgs, (k1, _) = frames
    assert 1950 <= len(k1) <= 2050
    h, w = imgs[0].shape
    counts, _, _ = np.histogram2d(k1.uv[:, 0], k1.uv[:, 1], bins=(8, 3), range=((0, w), (0, h)))
    assert np.count_nonzero(counts) == counts.size
    assert counts.max() < 0.15 * len(k1)


def test_initialization_matches_are_many_and_consistent(frames):
    ex, _, (k1, k2) = frames
    m = search_for_initialization(k1, k2, k1.uv.copy())
    ok = np.flatnonzero(m >= 0)
    # ORB-SLAM2 restarts initialization below 100 matches; a spread-out 2000-feature set gives ~200 here
    assert len(ok) > 150
    assert len(np.unique(m[ok])) == len(ok)
    # matches follow the forward motion: an epipolar model explains almost all of them
    F, inl = cv2.findFundamentalMat(k1.uv[ok], k2.uv[m[ok]], cv2.FM_RANSAC, 1.0, 0.999)
    assert inl.mean() > 0.85


def test_projection_with_zero_motion_matches_most_features(frames):
    ex, _, (k1, k2) = frames
    r = 15.0 * ex.scale_factors[k1.octave]
    match, dist = search_by_projection(k1.uv, r, k1.octave - 1, k1.octave + 1, k1.desc, k2, query_angle=k1.angle)
    assert (match >= 0).sum() > 800
