"""The accel-worker service process. All logic is in hetslam.services.accel_worker.

    python services/accel-worker/worker.py --config services/accel-worker/config.yaml
"""

import sys

from hetslam.services.accel_worker import main

if __name__ == "__main__":
    sys.exit(main())
