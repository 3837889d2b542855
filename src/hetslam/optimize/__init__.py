"""GTSAM-based optimization: motion-only BA of a frame and bundle adjustment of keyframes and points."""

from hetslam.optimize.bundle import BAResult, bundle_adjust, observation_chi2
from hetslam.optimize.pose import optimize_pose, reprojection_chi2
from hetslam.optimize.robust import CHI2_MONO, HUBER_DELTA

__all__ = ["BAResult", "CHI2_MONO", "HUBER_DELTA", "bundle_adjust", "observation_chi2", "optimize_pose",
           "reprojection_chi2"]
