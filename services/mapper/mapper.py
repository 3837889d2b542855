"""The mapper service process. All logic is in hetslam.services.mapper.

    python services/mapper/mapper.py --config services/mapper/config.yaml
"""

import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy loads: services share few cores

from hetslam.services.mapper import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main())
