"""hetslam: monocular ORB-SLAM2-style visual SLAM as services, with an accelerated map initialization."""

import os

# The tracker and the mapper already keep both cores busy; OpenBLAS threads on top of them made the
# small matrix work several times slower on 2-core machines. A caller's own setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"
