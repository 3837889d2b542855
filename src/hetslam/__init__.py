"""hetslam: monocular ORB-SLAM2-style visual SLAM as services, with an accelerated map initialization."""

__version__ = "0.1.0"
