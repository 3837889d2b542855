"""FAST corners per ~30 px cell with ORB-SLAM2's two thresholds (ORBextractor::ComputeKeyPointsOctTree).

ORB-SLAM2 runs FAST(iniThFAST) in every cell of a level and, where a cell yields nothing, FAST(minThFAST)
in that cell again. FAST scores do not depend on the threshold, so the corners FAST(iniTh) finds with
non-max suppression are exactly the FAST(minTh) corners whose score is >= iniTh; we therefore run
FAST(iniTh) once over the whole level and FAST(minTh) only on the cells (merged into runs of
neighbouring cells along a cell row) that got no strong corner. The one difference from ORB-SLAM2 is
non-max suppression across the cell borders, which ORB-SLAM2 cannot see and we do.
"""

from __future__ import annotations

import cv2
import numpy as np

EDGE_THRESHOLD = 19  # ORB-SLAM2: keypoints lie at least this far from the image border
CELL_SIZE = 30       # ORB-SLAM2's W
FAST_BORDER = 3      # FAST needs a radius-3 circle, so it never fires within 3 px of its (sub)image border
CELL_OVERLAP = 6     # ORB-SLAM2 extends every cell by 6 px so that the FAST borders tile the region


def detection_region(width: int, height: int) -> tuple[int, int, int, int]:
    """(min_x, max_x, min_y, max_y) of the region ORB-SLAM2 hands to FAST and to the quadtree
    (minBorderX = EDGE_THRESHOLD-3, maxBorderX = cols-EDGE_THRESHOLD+3)."""
    lo = EDGE_THRESHOLD - FAST_BORDER
    return lo, width - EDGE_THRESHOLD + FAST_BORDER, lo, height - EDGE_THRESHOLD + FAST_BORDER


def _keypoint_arrays(kps) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    if not kps:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32)
    pts = cv2.KeyPoint_convert(kps)
    response = np.fromiter((k.response for k in kps), dtype=np.float32, count=len(kps))
    return pts[:, 0].astype(np.int64), pts[:, 1].astype(np.int64), response


class CellFast:
    """FAST with ORB-SLAM2's per-cell threshold fallback; holds the two OpenCV detectors."""

    def __init__(self, ini_th_fast: int, min_th_fast: int):
        self.ini = cv2.FastFeatureDetector_create(int(ini_th_fast), True)
        self.min = cv2.FastFeatureDetector_create(int(min_th_fast), True)
        self.ini_th = int(ini_th_fast)

    def detect(self, level: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
        """Corners of one level image -> (x, y, response, (width, height)) with x, y relative to the
        detection region's corner (the coordinates the quadtree works in)."""
        rows, cols = level.shape
        min_x, max_x, min_y, max_y = detection_region(cols, rows)
        width, height = max_x - min_x, max_y - min_y
        if width <= 2 * FAST_BORDER or height <= 2 * FAST_BORDER:
            z = np.zeros(0, np.int64)
            return z, z, np.zeros(0, np.float32), (max(width, 0), max(height, 0))
        region = level[min_y:max_y, min_x:max_x]
        x, y, resp = _keypoint_arrays(self.ini.detect(region))

        n_cols, n_rows = max(width // CELL_SIZE, 1), max(height // CELL_SIZE, 1)
        w_cell, h_cell = -(-width // n_cols), -(-height // n_rows)  # ceil, as ORB-SLAM2
        # Cell (i, j) owns the pixels FAST can fire on inside ORB-SLAM2's sub-image for it.
        strong = np.zeros((n_rows, n_cols), bool)
        strong[(y - FAST_BORDER) // h_cell, (x - FAST_BORDER) // w_cell] = True

        weak_i, weak_j = np.nonzero(~strong)
        if len(weak_i) == 0:
            return x, y, resp, (width, height)
        wx, wy, wr = self._detect_weak_cells(region, weak_i, weak_j, w_cell, h_cell)
        return np.concatenate([x, wx]), np.concatenate([y, wy]), np.concatenate([resp, wr]), (width, height)

    def _detect_weak_cells(self, region, cell_i, cell_j, w_cell, h_cell):
        """FAST(minTh) on each listed cell's ORB-SLAM2 sub-image. The sub-images are laid side by side
        in one strip so OpenCV is called once; a corner counts only if it lies at least FAST_BORDER px
        inside its own sub-image, so its test circle saw only that cell's pixels."""
        height, width = region.shape
        tile_h, tile_w = h_cell + CELL_OVERLAP, w_cell + CELL_OVERLAP
        # zero padding so the last row / column of cells has full-size tiles (never inside a valid area)
        padded = cv2.copyMakeBorder(region, 0, tile_h, 0, tile_w, cv2.BORDER_CONSTANT, value=0)
        windows = np.lib.stride_tricks.sliding_window_view(padded, (tile_h, tile_w))
        tiles = windows[cell_i * h_cell, cell_j * w_cell]  # (K, tile_h, tile_w)
        strip = np.ascontiguousarray(tiles.transpose(1, 0, 2)).reshape(tile_h, -1)
        tx, ty, tr = _keypoint_arrays(self.min.detect(strip))
        k = tx // tile_w
        lx = tx - k * tile_w
        valid_w = np.minimum(tile_w, width - cell_j[k] * w_cell)
        valid_h = np.minimum(tile_h, height - cell_i[k] * h_cell)
        ok = (lx >= FAST_BORDER) & (lx < valid_w - FAST_BORDER) & (ty >= FAST_BORDER) & (ty < valid_h - FAST_BORDER)
        k, lx, ly = k[ok], lx[ok], ty[ok]
        return lx + cell_j[k] * w_cell, ly + cell_i[k] * h_cell, tr[ok]
