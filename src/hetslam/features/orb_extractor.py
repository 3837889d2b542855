"""ORB extractor following ORB-SLAM2's ORBextractor (Mur-Artal & Tardos 2017): scale pyramid, FAST
per cell with a threshold fallback, quadtree distribution per level, intensity-centroid orientation,
rBRIEF on the smoothed level."""

from __future__ import annotations

import numpy as np

from hetslam.features.descriptors import make_descriptor_engine, rbrief_descriptors
from hetslam.features.errors import FeatureError
from hetslam.features.fast_cells import CellFast, detection_region
from hetslam.features.keypoints import DESCRIPTOR_BYTES, Keypoints
from hetslam.features.orientation import PATCH_SIZE, ic_angles
from hetslam.features.pyramid import build_pyramid, features_per_level, level_scales, level_to_image
from hetslam.features.quadtree import distribute_quadtree


class ORBExtractor:
    """extract(gray) -> Keypoints. Parameters as ORB-SLAM2's settings (ORBextractor.nFeatures,
    scaleFactor, nLevels, iniThFAST, minThFAST)."""

    def __init__(self, n_features: int = 2000, scale_factor: float = 1.2, n_levels: int = 8,
                 ini_th_fast: int = 20, min_th_fast: int = 7):
        if n_features < 1:
            raise FeatureError(f"ORBExtractor: n_features must be >= 1, got {n_features}")
        if not 0 < min_th_fast <= ini_th_fast < 256:
            raise FeatureError(f"ORBExtractor: need 0 < min_th_fast <= ini_th_fast < 256, got {min_th_fast}, {ini_th_fast}")
        self.n_features = int(n_features)
        self.scale_factor = float(scale_factor)
        self.n_levels = int(n_levels)
        self.ini_th_fast = int(ini_th_fast)
        self.min_th_fast = int(min_th_fast)
        self.scale_factors, self.level_sigma2, self.inv_level_sigma2 = level_scales(scale_factor, n_levels)
        self.inv_scale_factors = 1.0 / self.scale_factors
        self.features_per_level = features_per_level(self.n_features, self.scale_factor, self.n_levels)
        self._fast = CellFast(ini_th_fast, min_th_fast)
        self._engine = make_descriptor_engine()

    def pyramid(self, gray: np.ndarray) -> list[np.ndarray]:
        return build_pyramid(self._check(gray), self.scale_factors)

    def extract(self, gray: np.ndarray) -> Keypoints:
        """Keypoints of a uint8 HxW image, level by level (level 0 first) as ORB-SLAM2 orders them."""
        levels = self.pyramid(gray)
        parts = []
        for level, image in enumerate(levels):
            x, y, resp, (width, height) = self._fast.detect(image)
            keep = distribute_quadtree(x, y, resp, width, height, int(self.features_per_level[level]))
            if len(keep) == 0:
                continue
            keep = keep[np.argsort(y[keep] * width + x[keep])]  # row-major order, for reproducible output
            min_x, _, min_y, _ = detection_region(image.shape[1], image.shape[0])
            lx, ly = x[keep] + min_x, y[keep] + min_y
            angle = ic_angles(image, lx, ly)
            desc, ok = rbrief_descriptors(self._engine, image, lx, ly, angle)
            parts.append((level_to_image(lx, ly, image.shape, gray.shape)[ok], np.full(ok.sum(), level, np.int32), angle[ok],
                          resp[keep][ok].astype(np.float64), desc[ok]))
        if not parts:
            return Keypoints(uv=np.zeros((0, 2)), octave=np.zeros(0, np.int32), angle=np.zeros(0), response=np.zeros(0),
                             size=np.zeros(0), desc=np.zeros((0, DESCRIPTOR_BYTES), np.uint8))
        uv, octave, angle, response, desc = (np.concatenate(p) for p in zip(*parts))
        size = np.floor(PATCH_SIZE * self.scale_factors[octave])  # ORB-SLAM2: int(PATCH_SIZE * scale)
        return Keypoints(uv=uv.astype(np.float64), octave=octave, angle=angle, response=response, size=size, desc=desc)

    @staticmethod
    def _check(gray: np.ndarray) -> np.ndarray:
        gray = np.asarray(gray)
        if gray.ndim != 2:
            raise FeatureError(f"ORBExtractor.extract: image must be 2-D gray (H,W), got shape {gray.shape}")
        if gray.dtype != np.uint8:
            raise FeatureError(f"ORBExtractor.extract: image must be uint8, got {gray.dtype}")
        return np.ascontiguousarray(gray)
