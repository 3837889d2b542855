"""The triangulation search: its band candidates are exactly the dense band test's, and its matches
those of a brute-force loop over all pairs (nearest in band [and same vocabulary node], ratio test
or none, one per target)."""

from __future__ import annotations

import numpy as np
import pytest

from hetslam.features import Keypoints, search_for_triangulation
from hetslam.features.distance import hamming_matrix
from hetslam.features.triangulation_search import CHI2_EPIPOLAR, EPIPOLE_MIN_DIST2, epipolar_band_pairs

LEVEL_SIGMA2 = 1.2 ** (2 * np.arange(8))
SCALE = 1.2 ** np.arange(8)


def _lines_through(e, n, rng):
    """n lines (a, b, c) through the point e and a random point of the image, in random scales."""
    through = np.column_stack([rng.uniform(0, 1240, n), rng.uniform(0, 376, n)])
    d = through - e
    ab = np.column_stack([d[:, 1], -d[:, 0]]) / np.hypot(d[:, 0], d[:, 1])[:, None] * rng.uniform(0.1, 10, n)[:, None]
    return np.column_stack([ab, -(ab @ e)])


@pytest.mark.parametrize("epipole", [(600.0, 180.0), (-3000.0, 250.0), (2.0e6, -1.0e6), (620.0, 5000.0)])
def test_band_pairs_are_the_dense_band_test(epipole):
    rng = np.random.default_rng(7)
    e = np.array(epipole)
    lines = _lines_through(e, 400, rng)
    # points near some lines (so that bands are not empty) and anywhere in a 1240 x 376 image
    p2 = np.column_stack([rng.uniform(0, 1240, 3000), rng.uniform(0, 376, 3000)])
    band2 = CHI2_EPIPOLAR * LEVEL_SIGMA2[rng.integers(0, 8, len(p2))]
    q, c = epipolar_band_pairs(lines, p2, band2, e)
    num = lines @ np.column_stack([p2, np.ones(len(p2))]).T
    den = lines[:, 0] ** 2 + lines[:, 1] ** 2
    dq, dc = np.nonzero(num * num < band2[None, :] * den[:, None])
    assert len(dq) > 100  # the test means something
    order = np.lexsort((c, q))
    assert np.array_equal(q[order], dq) and np.array_equal(c[order], dc)


def _brute_force(uv1, desc1, uv2, desc2, oct2, F12, e, th=50, ratio=0.6, nodes1=None, nodes2=None):
    far = ((uv2 - e) ** 2).sum(1) >= EPIPOLE_MIN_DIST2 * SCALE[oct2]
    lines = np.column_stack([uv1, np.ones(len(uv1))]) @ F12
    num = lines @ np.column_stack([uv2, np.ones(len(uv2))]).T
    ok = (num ** 2 < CHI2_EPIPOLAR * LEVEL_SIGMA2[oct2][None, :] * (lines[:, :2] ** 2).sum(1)[:, None]) & far[None, :]
    if nodes1 is not None:
        ok &= (nodes1[:, None] == nodes2[None, :]) & (nodes1[:, None] >= 0)
    d = hamming_matrix(desc1, desc2).astype(np.int64)
    best = {}
    for i in range(len(uv1)):
        js = np.flatnonzero(ok[i])
        if len(js) == 0:
            continue
        order = js[np.lexsort((js, d[i, js]))]
        b = order[0]
        second = d[i, order[1]] if len(order) > 1 else np.iinfo(np.int64).max
        if d[i, b] <= th and (ratio is None or d[i, b] < ratio * second):
            if b not in best or d[i, b] < d[best[b], b]:  # lower query index wins ties
                best[b] = i
    return sorted((i, j) for j, i in best.items())


@pytest.mark.parametrize("with_nodes", [False, True])
def test_matches_equal_a_brute_force_loop(with_nodes):
    rng = np.random.default_rng(3)
    K = np.array([[700.0, 0, 620], [0, 700.0, 188], [0, 0, 1]])
    R = np.eye(3)
    t = np.array([0.1, 0.0, -1.0])  # forward motion: the epipole inside the image, as on KITTI
    X = np.column_stack([rng.uniform(-15, 15, 1500), rng.uniform(-3, 3, 1500), rng.uniform(5, 40, 1500)])
    x1 = X @ K.T
    uv1 = x1[:, :2] / x1[:, 2:]
    x2 = (X @ R.T + t) @ K.T
    uv2 = x2[:, :2] / x2[:, 2:] + rng.normal(0, 0.7, (1500, 2))
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    Kinv = np.linalg.inv(K)
    F21 = Kinv.T @ tx @ R @ Kinv  # x2' F21 x1 = 0
    F12 = F21.T  # x1' F12 x2 = 0
    e = (K @ t)[:2] / t[2]
    desc1 = rng.integers(0, 256, (1500, 32), dtype=np.uint8)
    desc2 = desc1.copy()
    flips = rng.integers(0, 256, (1500, 32), dtype=np.uint8) & rng.integers(0, 256, (1500, 32), dtype=np.uint8) \
        & rng.integers(0, 256, (1500, 32), dtype=np.uint8)  # ~1/8 of the bits: distances ~32
    desc2 ^= flips
    oct2 = rng.integers(0, 8, 1500)
    ones = np.ones(1500)
    kp1 = Keypoints(uv=uv1, octave=np.zeros(1500, np.int32), angle=0 * ones, response=ones, size=31 * ones, desc=desc1)
    kp2 = Keypoints(uv=uv2, octave=oct2.astype(np.int32), angle=0 * ones, response=ones, size=31 * ones, desc=desc2)
    free = np.ones(1500, bool)
    if with_nodes:  # vocabulary nodes: the true partner shares its node 90 % of the time; -1: no node
        nodes1 = rng.integers(-1, 12, 1500)
        nodes2 = np.where(rng.random(1500) < 0.9, nodes1, rng.integers(-1, 12, 1500))
        got = search_for_triangulation(kp1, kp2, F12, e, LEVEL_SIGMA2, SCALE, free, free, nn_ratio=None,
                                       nodes1=nodes1, nodes2=nodes2)
        want = _brute_force(uv1, desc1, uv2, desc2, oct2, F12, e, ratio=None, nodes1=nodes1, nodes2=nodes2)
    else:
        got = search_for_triangulation(kp1, kp2, F12, e, LEVEL_SIGMA2, SCALE, free, free)
        want = _brute_force(uv1, desc1, uv2, desc2, oct2, F12, e)
    assert len(want) > 300
    assert [tuple(p) for p in got.tolist()] == want
