"""Accelerator layer: one job contract (normalize, ransac_hf, orb_extract), backends numpy | opencl | fpga | cuda.

    from hetslam.accel import RansacJob, run_job
    res = run_job(RansacJob(x1, x2, iterations=200, sigma=1.0, seed=0), backend="numpy")
"""

from hetslam.accel.backends import BACKENDS, backend_devices, backend_unavailable_reason, list_devices, run_job
from hetslam.accel.capabilities import DeviceCapabilities
from hetslam.accel.errors import AccelJobError
from hetslam.accel.jobs import NormalizeJob, NormalizeResult, OrbJob, OrbResult, RansacJob, RansacResult
from hetslam.accel.sampling import sample_sets

__all__ = [
    "AccelJobError",
    "BACKENDS",
    "DeviceCapabilities",
    "NormalizeJob",
    "NormalizeResult",
    "OrbJob",
    "OrbResult",
    "RansacJob",
    "RansacResult",
    "backend_devices",
    "backend_unavailable_reason",
    "list_devices",
    "run_job",
    "sample_sets",
]
