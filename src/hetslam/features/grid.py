"""Area queries over the keypoints of one image (ORB-SLAM2 Frame::GetFeaturesInArea).

ORB-SLAM2 buckets keypoints in a 64x48 grid. Here keypoints are sorted by (level, row band, u): a
query square then touches one contiguous run of the sorted array per (level, band) it overlaps. The
run's ends come from a table of where every COLUMN_WIDTH-px column of every (level, band) starts (built
with one bincount), so many queries are answered together without a Python loop or a binary search;
the run may start and end up to a column early / late, and the exact |u - x| < r test drops those.
"""

from __future__ import annotations

import numpy as np

from hetslam.features.errors import FeatureError

BAND_HEIGHT = 16.0  # px; a radius-r query reads about (2r + BAND_HEIGHT) / height of the keypoints
COLUMN_WIDTH = 8.0  # px; a query run reads up to 2 columns' keypoints beyond its square (then filtered)


def _broadcast(name: str, value, m: int, dtype) -> np.ndarray:
    a = np.asarray(value, dtype=dtype)
    if a.ndim == 0:
        return np.full(m, a, dtype=dtype)
    if a.shape != (m,):
        raise FeatureError(f"FeatureGrid.in_areas: {name} must be a scalar or ({m},), got {a.shape}")
    return a


class FeatureGrid:
    """Index of keypoints (uvu (N,2) undistorted pixels, octave (N,)) for square-window queries.

    bounds = (min_x, max_x, min_y, max_y), as PinholeCamera.image_bounds(); keypoints outside are left
    out of every query (ORB-SLAM2 does not put them in its grid). None: the keypoints' own extent."""

    def __init__(self, uvu: np.ndarray, octave: np.ndarray, bounds: tuple[float, float, float, float] | None = None):
        uvu = np.asarray(uvu, np.float64)
        octave = np.asarray(octave)
        if uvu.ndim != 2 or uvu.shape[1] != 2:
            raise FeatureError(f"FeatureGrid: uvu must be (N,2), got {uvu.shape}")
        if octave.shape != (len(uvu),):
            raise FeatureError(f"FeatureGrid: octave must be ({len(uvu)},), got {octave.shape}")
        if bounds is None:
            bounds = (uvu[:, 0].min(), uvu[:, 0].max(), uvu[:, 1].min(), uvu[:, 1].max()) if len(uvu) else (0.0, 1.0, 0.0, 1.0)
        min_x, max_x, min_y, max_y = (float(b) for b in bounds)
        if not (max_x >= min_x and max_y >= min_y):
            raise FeatureError(f"FeatureGrid: bounds must be (min_x, max_x, min_y, max_y) with min <= max, got {bounds}")
        self.uvu, self.octave, self.bounds = uvu, octave, (min_x, max_x, min_y, max_y)
        self._width = max_x - min_x
        self._stride = self._width + 1.0
        self._n_bands = int(np.floor((max_y - min_y) / BAND_HEIGHT)) + 1
        inside = np.flatnonzero((uvu[:, 0] >= min_x) & (uvu[:, 0] <= max_x) & (uvu[:, 1] >= min_y) & (uvu[:, 1] <= max_y))
        oct_in = octave[inside].astype(np.int64)
        if len(oct_in) and oct_in.min() < 0:
            raise FeatureError("FeatureGrid: octave must be >= 0")
        self._n_levels = int(oct_in.max()) + 1 if len(oct_in) else 1
        band = np.floor((uvu[inside, 1] - min_y) / BAND_HEIGHT)
        # sorted by (level, band, u): a query square reads one contiguous run per (level, band)
        key = (oct_in * self._n_bands + band) * self._stride + (uvu[inside, 0] - min_x)
        order = np.argsort(key, kind="stable")
        self._keys = key[order]
        self._index = inside[order]
        # start of every (level, band, column) in the sorted order: sorted by (cell, u) is sorted by
        # (cell, column), so a count per bin and a cumulative sum give the starts (the last entry = N)
        self._n_cols = int(np.floor(self._width / COLUMN_WIDTH)) + 1
        col = np.minimum(np.floor((uvu[inside, 0] - min_x) / COLUMN_WIDTH).astype(np.int64), self._n_cols - 1)
        bins = (oct_in * self._n_bands + band.astype(np.int64)) * self._n_cols + col
        n_bins = self._n_levels * self._n_bands * self._n_cols
        self._col_start = np.zeros(n_bins + 1, np.int64)
        np.cumsum(np.bincount(bins, minlength=n_bins), out=self._col_start[1:])
        # per-axis copies in sorted order: gathering from 1-D arrays is much cheaper than from (N,2)
        self._u = uvu[self._index, 0].copy()
        self._v = uvu[self._index, 1].copy()

    def __len__(self) -> int:
        return len(self.uvu)

    def in_areas(self, x, y, r, min_level=-1, max_level=-1) -> tuple[np.ndarray, np.ndarray]:
        """All (query, keypoint) pairs with |u - x| < r, |v - y| < r and the level limits (ORB-SLAM2:
        octave >= min_level; octave <= max_level unless max_level < 0). x, y (M,); r, min_level,
        max_level scalars or (M,). Returns (query_idx, kp_idx), grouped by query."""
        x = np.asarray(x, np.float64).ravel()
        m = len(x)
        y = _broadcast("y", y, m, np.float64)
        r = _broadcast("r", r, m, np.float64)
        min_level = _broadcast("min_level", min_level, m, np.int64)
        max_level = _broadcast("max_level", max_level, m, np.int64)
        empty = (np.zeros(0, np.int64), np.zeros(0, np.int64))
        if m == 0 or len(self._keys) == 0:
            return empty
        min_x, _, min_y, _ = self.bounds
        b0 = np.maximum(np.floor((y - r - min_y) / BAND_HEIGHT), 0).astype(np.int64)
        b1 = np.minimum(np.floor((y + r - min_y) / BAND_HEIGHT), self._n_bands - 1).astype(np.int64)
        l0 = np.maximum(min_level, 0)
        l1 = np.where(max_level < 0, self._n_levels - 1, np.minimum(max_level, self._n_levels - 1))
        n_b = np.maximum(b1 - b0 + 1, 0)
        n_l = np.maximum(l1 - l0 + 1, 0)
        n_rows = np.where(r > 0, n_b * n_l, 0)
        q = np.repeat(np.arange(m), n_rows)
        if len(q) == 0:
            return empty
        j = np.arange(len(q)) - np.repeat(np.cumsum(n_rows) - n_rows, n_rows)  # row within its query
        nbq = n_b[q]
        cell = (l0[q] + j // nbq) * self._n_bands + b0[q] + j % nbq
        # columns of x - r and x + r, clipped to the image: every keypoint with u in [x - r, x + r]
        # lies in a column between them
        xq, rq = x[q], r[q]
        c0 = np.clip(np.floor((xq - rq - min_x) / COLUMN_WIDTH), 0, self._n_cols - 1).astype(np.int64)
        c1 = np.clip(np.floor((xq + rq - min_x) / COLUMN_WIDTH), 0, self._n_cols - 1).astype(np.int64)
        base = cell * self._n_cols
        lo = self._col_start[base + c0]
        hi = self._col_start[base + c1 + 1]
        cnt = hi - lo
        qq = np.repeat(q, cnt)
        pos = np.repeat(lo, cnt) + (np.arange(len(qq)) - np.repeat(np.cumsum(cnt) - cnt, cnt))
        rq = r[qq]
        ok = np.abs(self._u[pos] - x[qq]) < rq
        ok &= np.abs(self._v[pos] - y[qq]) < rq
        return qq[ok], self._index[pos[ok]]

    def in_area(self, x: float, y: float, r: float, min_level: int = -1, max_level: int = -1) -> np.ndarray:
        """Indices (ascending) of the keypoints in the square of half-side r around (x, y)."""
        _, k = self.in_areas(np.array([x], np.float64), y, r, min_level, max_level)
        return np.sort(k)
