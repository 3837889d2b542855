"""The two-view scenes of the geometry, initializer and optimizer tests: hetslam.accel.scenes's
generator with these tests' defaults (a 0.6 m baseline rotated (2, -4, 1) deg, 0.5 px noise, 20 %
outliers, planar as a flag: every point on a plane 4 m ahead tilted 20 deg about y, far enough
from fronto-parallel that the homography's motion is not ambiguous)."""

from __future__ import annotations

import numpy as np

from hetslam.accel.scenes import IMAGE_SIZE, K_TUM1, TwoViewScene, project  # noqa: F401  (the tests' camera)
from hetslam.accel.scenes import two_view_scene as _two_view_scene

TILTED = (np.sin(np.radians(20.0)), 0.0, np.cos(np.radians(20.0)))


def two_view_scene(n: int = 500, planar: bool = False, noise_px: float = 0.5, outlier_ratio: float = 0.2,
                   rotation_deg=(2.0, -4.0, 1.0), translation=(0.6, 0.05, 0.1), seed: int = 0) -> TwoViewScene:
    return _two_view_scene(n, planar=1.0 if planar else 0.0, outliers=outlier_ratio, noise_px=noise_px, seed=seed,
                           rotation_deg=rotation_deg, translation=translation, plane=(TILTED, 4.0))
