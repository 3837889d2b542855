import numpy as np
import pytest

from hetslam.features import FeatureError, FeatureGrid, hamming_matrix, hamming_pairs, hamming_rows
from hetslam.features import distance as hamming_mod


def _brute(uv, octave, x, y, r, lo, hi, bounds):
    inside = (uv[:, 0] >= bounds[0]) & (uv[:, 0] <= bounds[1]) & (uv[:, 1] >= bounds[2]) & (uv[:, 1] <= bounds[3])
    ok = inside & (np.abs(uv[:, 0] - x) < r) & (np.abs(uv[:, 1] - y) < r) & (octave >= lo)
    if hi >= 0:
        ok &= octave <= hi
    return np.flatnonzero(ok)


def test_in_area_equals_brute_force_and_batched_equals_single():
    rng = np.random.default_rng(0)
    uv = rng.uniform([-5, -5], [1231, 375], (3000, 2))
    octave = rng.integers(0, 8, 3000)
    bounds = (0.0, 1226.0, 0.0, 370.0)
    grid = FeatureGrid(uv, octave, bounds)
    m = 300
    x, y = rng.uniform(-50, 1300, m), rng.uniform(-50, 420, m)
    r = rng.uniform(0, 120, m)
    lo = rng.integers(-1, 8, m)
    hi = np.where(rng.random(m) < 0.3, -1, lo + rng.integers(0, 3, m))
    q, k = grid.in_areas(x, y, r, lo, hi)
    for i in range(m):
        want = _brute(uv, octave, x[i], y[i], r[i], lo[i], hi[i], bounds)
        assert np.array_equal(np.sort(k[q == i]), want)
        assert np.array_equal(grid.in_area(x[i], y[i], r[i], lo[i], hi[i]), want)


def test_in_area_level_rule_and_strict_window():
    uv = np.array([[10.0, 10.0], [20.0, 10.0], [10.0, 20.0]])
    grid = FeatureGrid(uv, np.array([0, 1, 2]), (0, 100, 0, 100))
    assert grid.in_area(10, 10, 10).tolist() == [0]  # |dx| < r is strict, as ORB-SLAM2
    assert grid.in_area(10, 10, 10.5).tolist() == [0, 1, 2]
    assert grid.in_area(10, 10, 10.5, min_level=1).tolist() == [1, 2]
    assert grid.in_area(10, 10, 10.5, max_level=1).tolist() == [0, 1]
    assert grid.in_area(10, 10, 10.5, min_level=-1, max_level=0).tolist() == [0]


def test_grid_rejects_bad_shapes():
    with pytest.raises(FeatureError):
        FeatureGrid(np.zeros((3, 3)), np.zeros(3, int))
    with pytest.raises(FeatureError):
        FeatureGrid(np.zeros((3, 2)), np.zeros(4, int))
    grid = FeatureGrid(np.zeros((3, 2)), np.zeros(3, int))
    with pytest.raises(FeatureError):
        grid.in_areas(np.zeros(2), np.zeros(3), 1.0)


def _naive(a, b):
    return np.array([sum(bin(int(p) ^ int(q)).count("1") for p, q in zip(ra, rb)) for ra, rb in zip(a, b)])


def test_hamming_pairs_rows_and_matrix_agree_with_bit_counting(monkeypatch):
    rng = np.random.default_rng(1)
    a = rng.integers(0, 256, (40, 32), dtype=np.uint8)
    b = rng.integers(0, 256, (40, 32), dtype=np.uint8)
    want = _naive(a, b)
    assert np.array_equal(hamming_pairs(a, b), want)
    assert np.array_equal(hamming_pairs(a, a), np.zeros(40))
    assert np.array_equal(hamming_pairs(a, ~a), np.full(40, 256))
    ia, ib = rng.integers(0, 40, 100), rng.integers(0, 40, 100)
    assert np.array_equal(hamming_rows(a, ia, b, ib), _naive(a[ia], b[ib]))
    full = hamming_matrix(a, b[:25])
    assert full.shape == (40, 25)
    assert np.array_equal(np.diag(full[:25]), want[:25])
    assert np.array_equal(full[3], _naive(np.repeat(a[3:4], 25, 0), b[:25]))
    # the byte lookup table used where numpy has no bitwise_count gives the same
    monkeypatch.delattr(np, "bitwise_count", raising=False)
    assert np.array_equal(hamming_mod._popcount_rows(np.bitwise_xor(a, b)), want)


def test_hamming_rejects_bad_descriptors():
    with pytest.raises(FeatureError):
        hamming_pairs(np.zeros((3, 32), np.uint8), np.zeros((4, 32), np.uint8))
    with pytest.raises(FeatureError):
        hamming_matrix(np.zeros((3, 16), np.uint8), np.zeros((3, 16), np.uint8))
    with pytest.raises(FeatureError):
        hamming_pairs(np.zeros((3, 32), np.int32), np.zeros((3, 32), np.int32))


def test_in_area_on_column_and_band_edges_equals_brute_force():
    """Keypoints on the grid's column / band boundaries and on the image border, queries around them."""
    from hetslam.features.grid import BAND_HEIGHT, COLUMN_WIDTH

    bounds = (0.0, 100.0, 0.0, 64.0)
    xs = np.concatenate([np.arange(0, 101, COLUMN_WIDTH), [100.0, 99.999, 0.001]])
    ys = np.concatenate([np.arange(0, 65, BAND_HEIGHT), [64.0, 63.999]])
    uv = np.array([(x, y) for x in xs for y in ys], float)
    octave = np.arange(len(uv)) % 3
    grid = FeatureGrid(uv, octave, bounds)
    rng = np.random.default_rng(1)
    for x, y in uv[rng.choice(len(uv), 40, replace=False)]:
        for r in (COLUMN_WIDTH, COLUMN_WIDTH + 1e-9, 0.5, 17.0, 200.0):
            for lo, hi in ((-1, -1), (1, 1), (0, 2)):
                want = _brute(uv, octave, x, y, r, lo, hi, bounds)
                assert np.array_equal(grid.in_area(x, y, r, lo, hi), want), (x, y, r, lo, hi)
