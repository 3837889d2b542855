"""The accel-worker service process. All logic is in hetslam.transport.worker.

    python services/accel-worker/worker.py --config services/accel-worker/config.yaml
"""

import sys

from hetslam.transport.worker import main

if __name__ == "__main__":
    sys.exit(main())
