"""Matchers on constructed cases: known correspondences plus distractors."""

import numpy as np
import pytest

from hetslam.features import (
    FeatureError, Keypoints, match_by_descriptors, rotation_consistent, search_by_projection,
    search_for_initialization, search_for_triangulation_knn,
    search_for_triangulation,
)
from hetslam.features.rotation import rotation_bins, three_maxima


def _flip_bits(desc, n_bits, rng):
    out = desc.copy()
    for row in out:
        bits = rng.choice(256, n_bits, replace=False)
        np.bitwise_xor.at(row, bits // 8, (1 << (bits % 8)).astype(np.uint8))
    return out


def _kp(uv, desc, octave=None, angle=None):
    n = len(uv)
    return Keypoints(uv=np.asarray(uv, float), octave=np.zeros(n, np.int32) if octave is None else np.asarray(octave, np.int32),
                     angle=np.zeros(n) if angle is None else np.asarray(angle, float), response=np.ones(n),
                     size=np.full(n, 31.0), desc=desc)


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def test_rotation_histogram_rules():
    # ORB-SLAM2 as shipped: bins of 30 degrees, 345..360 in bin 12
    assert rotation_bins(np.array([0.0, 14.9, 15.0, 44.0, 346.0, -10.0])).tolist() == [0, 0, 1, 1, 12, 12]
    assert rotation_bins(np.array([0.0, 5.9, 6.0, 357.0]), orbslam2_bins=False).tolist() == [0, 0, 1, 0]
    assert three_maxima(np.array([0, 10, 1, 5, 0])) == [1, 3, 2]
    assert three_maxima(np.array([0, 100, 9, 50])) == [1, 3]      # 9 < 0.1 * 100
    assert three_maxima(np.array([100, 9, 5])) == [0]
    assert three_maxima(np.array([4, 4, 4, 4])) == [0, 1, 2]      # ties: earliest bins
    diff = np.concatenate([np.full(50, 2.0), np.full(20, 92.0), np.full(8, 181.0), np.full(3, 270.0)])
    keep = rotation_consistent(diff)
    assert keep[:78].all() and not keep[78:].any()


def test_search_by_projection_finds_true_points_and_respects_radius_levels_taken(rng):
    n = 400
    uv = rng.uniform([30, 30], [1190, 340], (n, 2))
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    octave = rng.integers(0, 4, n)
    kp = _kp(uv, desc, octave)
    # queries: noisy copies of the first 200 keypoints (descriptors 10 bits off, 2 px off)
    m = 200
    proj = uv[:m] + rng.normal(0, 1.0, (m, 2))
    qdesc = _flip_bits(desc[:m], 10, rng)
    match, dist = search_by_projection(proj, 6.0, octave[:m] - 1, octave[:m] + 1, qdesc, kp)
    assert np.array_equal(match, np.arange(m)) and np.all(dist == 10)
    # out of radius -> nothing
    far, _ = search_by_projection(proj + 20.0, 6.0, -1, -1, qdesc, kp)
    assert np.all((far == -1) | (np.abs(uv[np.maximum(far, 0)] - proj - 20).max(1) < 6))
    assert (far == np.arange(m)).sum() == 0
    # level limits exclude the true keypoint
    wrong, _ = search_by_projection(proj, 6.0, octave[:m] + 1, octave[:m] + 2, qdesc, kp)
    assert (wrong == np.arange(m)).sum() == 0
    # taken keypoints are skipped
    taken = np.zeros(n, bool)
    taken[:50] = True
    t, _ = search_by_projection(proj, 6.0, -1, -1, qdesc, kp, target_taken=taken)
    assert np.all(t[:50] != np.arange(50)) and np.array_equal(t[50:], np.arange(50, m))
    # th: 10-bit error rejected with th=5
    strict, _ = search_by_projection(proj, 6.0, -1, -1, qdesc, kp, th=5)
    assert np.all(strict == -1)


def test_search_by_projection_uniqueness_keeps_nearest_and_ratio_on_same_level(rng):
    desc = rng.integers(0, 256, (3, 32), dtype=np.uint8)
    kp = _kp([[100, 100], [103, 100], [300, 300]], desc, octave=[0, 0, 1])
    q_desc = np.stack([_flip_bits(desc[:1], 20, rng)[0], _flip_bits(desc[:1], 5, rng)[0]])
    match, dist = search_by_projection(np.array([[100.0, 100], [101.0, 100]]), 10.0, -1, -1, q_desc, kp)
    assert match.tolist() == [-1, 0] and dist.tolist() == [-1, 5]
    # ratio: two same-level candidates at similar distances -> rejected with nn_ratio, kept without
    twin = np.stack([desc[0], _flip_bits(desc[:1], 2, rng)[0], desc[2]])
    kp2 = _kp([[100, 100], [103, 100], [300, 300]], twin, octave=[0, 0, 1])
    q = _flip_bits(desc[:1], 30, rng)  # ~30 bits from both twins: best > 0.8 * second
    assert search_by_projection(np.array([[100.0, 100]]), 10.0, -1, -1, q, kp2, nn_ratio=0.8)[0][0] == -1
    assert search_by_projection(np.array([[100.0, 100]]), 10.0, -1, -1, q, kp2)[0][0] in (0, 1)
    # second best on another level: ratio not applied (ORB-SLAM2)
    kp3 = _kp([[100, 100], [103, 100], [300, 300]], twin, octave=[0, 1, 1])
    assert search_by_projection(np.array([[100.0, 100]]), 10.0, -1, -1, q, kp3, nn_ratio=0.8)[0][0] in (0, 1)


def test_search_by_projection_rotation_filter_and_fuse_gate(rng):
    n = 120
    uv = np.column_stack([np.linspace(40, 1180, n), np.full(n, 100.0)])
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    angle = rng.uniform(0, 360, n)
    kp = _kp(uv, desc, angle=angle)
    q_angle = angle + 40.0  # consistent rotation ...
    q_angle[:10] += 150.0    # ... except 10 outliers
    match, _ = search_by_projection(uv + 0.5, 4.0, -1, -1, desc, kp, query_angle=q_angle)
    assert np.all(match[:10] == -1) and np.array_equal(match[10:], np.arange(10, n))
    inv_s2 = np.array([1.0])
    gated, _ = search_by_projection(uv + 2.0, 4.0, -1, -1, desc, kp, max_chi2=5.99, inv_level_sigma2=inv_s2)
    assert np.all(gated == -1)  # error^2 = 8 > 5.99
    ok, _ = search_by_projection(uv + 1.0, 4.0, -1, -1, desc, kp, max_chi2=5.99, inv_level_sigma2=inv_s2)
    assert np.array_equal(ok, np.arange(n))
    with pytest.raises(FeatureError):
        search_by_projection(uv, 4.0, -1, -1, desc[:5], kp)


def test_search_for_initialization_window_level_ratio(rng):
    n = 300
    uv1 = rng.uniform([30, 30], [1190, 340], (n, 2))
    desc1 = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    octave1 = np.where(np.arange(n) < 250, 0, 1)
    shift = np.array([15.0, -5.0])
    uv2 = uv1 + shift
    desc2 = _flip_bits(desc1, 12, rng)
    octave2 = octave1.copy()
    octave2[240:250] = 1  # level-0 in frame 1, level 1 in frame 2: not matched (level0 only)
    ang = rng.uniform(0, 360, n)
    kp1 = _kp(uv1, desc1, octave1, ang)
    kp2 = _kp(uv2, desc2, octave2, ang - 7.0)
    m = search_for_initialization(kp1, kp2, uv1.copy(), window=100)
    assert np.array_equal(m[:240], np.arange(240)) and np.all(m[240:] == -1)
    # with a window smaller than the shift nothing true is found
    m_small = search_for_initialization(kp1, kp2, uv1.copy(), window=10)
    assert (m_small == np.arange(n)).sum() == 0
    # a distractor identical to the true point at the same level kills the match (ratio 0.9)
    kp2b = _kp(np.vstack([uv2, uv2[:1] + 3]), np.vstack([desc2, desc2[:1]]), np.append(octave2, 0), np.append(ang - 7.0, 0))
    mb = search_for_initialization(kp1, kp2b, uv1.copy())
    assert mb[0] == -1 and np.array_equal(mb[1:240], np.arange(1, 240))
    with pytest.raises(FeatureError):
        search_for_initialization(kp1, kp2, uv1[:5])


def test_match_by_descriptors_ratio_uniqueness_rotation(rng):
    nb = 500
    desc_b = rng.integers(0, 256, (nb, 32), dtype=np.uint8)
    perm = rng.permutation(nb)[:200]
    desc_a = _flip_bits(desc_b[perm], 15, rng)
    idx, dist = match_by_descriptors(desc_a, desc_b)
    assert np.array_equal(idx, perm) and np.all(dist == 15)
    # two a's with the same nearest b: the nearer keeps it
    a2 = np.stack([_flip_bits(desc_b[:1], 20, rng)[0], _flip_bits(desc_b[:1], 8, rng)[0]])
    idx2, _ = match_by_descriptors(a2, desc_b)
    assert idx2.tolist() == [-1, 0]
    # rotation check drops the odd ones out
    ang_b = rng.uniform(0, 360, nb)
    ang_a = ang_b[perm] + 10.0
    ang_a[:5] += 180.0
    idx3, _ = match_by_descriptors(desc_a, desc_b, angle_a=ang_a, angle_b=ang_b)
    assert np.all(idx3[:5] == -1) and np.array_equal(idx3[5:], perm[5:])
    assert match_by_descriptors(desc_a[:0], desc_b)[0].shape == (0,)


def _two_view(rng, n=300):
    """Points seen by two cameras (K, R, t), F12 as ORB-SLAM2 ComputeF12 (x1' F12 x2 = 0)."""
    K = np.array([[700.0, 0, 600], [0, 700, 180], [0, 0, 1]])
    X = np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-2, 2, n), rng.uniform(6, 30, n)])
    a = np.deg2rad(5)
    R21 = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    t21 = np.array([-1.0, 0.05, -0.2])
    def proj(P):
        p = P @ K.T
        return p[:, :2] / p[:, 2:]
    uv1, uv2 = proj(X), proj(X @ R21.T + t21)
    R12, t12 = R21.T, -R21.T @ t21
    tx = np.array([[0, -t12[2], t12[1]], [t12[2], 0, -t12[0]], [-t12[1], t12[0], 0]])
    Kinv = np.linalg.inv(K)
    F12 = Kinv.T @ tx @ R12 @ Kinv
    C1_in_2 = t21  # camera-1 centre (origin) in frame 2
    e2 = (K @ C1_in_2)[:2] / C1_in_2[2]
    return uv1, uv2, F12, e2


@pytest.mark.parametrize("search", [search_for_triangulation_knn, search_for_triangulation])
def test_search_for_triangulation_epipolar_free_masks_orientation(rng, search):
    """The triangulation matchers of local mapping: band, epipole, free masks, orientation, bad F."""
    uv1, uv2, F12, e2 = _two_view(rng)
    n = len(uv1)
    x1h, x2h = np.column_stack([uv1, np.ones(n)]), np.column_stack([uv2, np.ones(n)])
    assert np.abs(np.einsum("ij,jk,ik->i", x1h, F12, x2h)).max() < 1e-9
    desc1 = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    desc2 = _flip_bits(desc1, 10, rng)
    # a distractor in image 2 with the same descriptor but off the epipolar line
    perm = rng.permutation(n)
    uv2d = np.vstack([uv2, uv2[perm[:50]] + [0, 40]])
    desc2d = np.vstack([desc2, desc1[perm[:50]]])
    level_sigma2 = 1.2 ** (2 * np.arange(8))
    scale = 1.2 ** np.arange(8)
    kp1 = _kp(uv1, desc1, angle=np.zeros(n))
    kp2 = _kp(uv2d, desc2d, angle=np.zeros(len(uv2d)))
    every1, every2 = np.ones(n, bool), np.ones(len(uv2d), bool)
    # the distractor (distance 0) is each kp1's nearest descriptor: the band must pass over it
    pairs = search(kp1, kp2, F12, e2, level_sigma2, scale, every1, every2, nn_ratio=None)
    near_e = ((uv2 - e2) ** 2).sum(1) < 100
    want = np.flatnonzero(~near_e)
    assert np.array_equal(pairs[:, 0], want) and np.array_equal(pairs[:, 1], want)
    free1 = np.ones(n, bool)
    free1[:100] = False
    free2 = np.ones(len(uv2d), bool)
    free2[100:150] = False
    p2 = search(kp1, kp2, F12, e2, level_sigma2, scale, free1, free2, nn_ratio=None)
    assert p2[:, 0].min() >= 100 and not np.isin(p2[:, 1], np.arange(100, 150)).any()
    # orientation: 20 pairs with an inconsistent angle are dropped
    ang2 = np.zeros(len(uv2d))
    ang2[200:220] = 170.0
    kp2r = _kp(uv2d, desc2d, angle=ang2)
    p3 = search(kp1, kp2r, F12, e2, level_sigma2, scale, every1, every2, nn_ratio=None, check_orientation=True)
    assert not np.isin(np.arange(200, 220), p3[:, 0]).any() and len(p3) >= len(want) - 20
    with pytest.raises(FeatureError):
        search(kp1, kp2, np.eye(2), e2, level_sigma2, scale, every1, every2)
