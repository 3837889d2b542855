"""The tracker service process. All logic is in hetslam.services.tracker.

    python services/tracker/tracker.py --config services/tracker/config.yaml
"""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads: services share few cores

from hetslam.services.tracker import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
