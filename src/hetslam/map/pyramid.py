"""Scale pyramid constants shared by the tracker and the mapper (ORB-SLAM2's mvScaleFactor & co.)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class ScalePyramid:
    scale_factor: float
    n_levels: int
    scale_factors: np.ndarray = field(init=False, repr=False, compare=False)
    level_sigma2: np.ndarray = field(init=False, repr=False, compare=False)
    inv_level_sigma2: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        scales = self.scale_factor ** np.arange(self.n_levels, dtype=np.float64)
        object.__setattr__(self, "scale_factors", scales)
        object.__setattr__(self, "level_sigma2", scales**2)
        object.__setattr__(self, "inv_level_sigma2", 1.0 / scales**2)

    @property
    def log_scale_factor(self) -> float:
        return float(np.log(self.scale_factor))

    def predict_level(self, dist: np.ndarray, max_dist: np.ndarray) -> np.ndarray:
        """Pyramid level at which a point of max_dist is expected at distance dist (MapPoint::PredictScale)."""
        ratio = np.asarray(max_dist, float) / np.maximum(np.asarray(dist, float), 1e-12)
        level = np.ceil(np.log(np.maximum(ratio, 1e-12)) / self.log_scale_factor)
        return np.clip(level, 0, self.n_levels - 1).astype(np.int64)
