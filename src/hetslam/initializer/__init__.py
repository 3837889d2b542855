"""ORB-SLAM2 monocular map initializer: RANSAC H/F through hetslam.accel, then reconstruction."""

from hetslam.initializer.monocular import MIN_MATCHES, InitResult, initialize

__all__ = ["MIN_MATCHES", "InitResult", "initialize"]
