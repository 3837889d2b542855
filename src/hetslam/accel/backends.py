"""Backend registry: which backends exist, which devices they find, and run_job dispatch.

Backends are imported lazily so a missing optional runtime (CuPy, an OpenCL ICD) only makes that
backend report no devices; it never breaks the numpy reference.
"""

from __future__ import annotations

import os
import platform

from hetslam.accel.capabilities import DeviceCapabilities
from hetslam.accel.errors import AccelJobError
from hetslam.accel.jobs import NormalizeJob, OrbJob, RansacJob

BACKENDS = ("numpy", "opencl", "fpga", "cuda")
JOBS = ("normalize", "ransac_hf", "orb_extract")


def _numpy_devices() -> list[DeviceCapabilities]:
    return [
        DeviceCapabilities(
            backend="numpy", name="numpy", type="cpu", vendor=platform.processor() or platform.machine(),
            compute_units=os.cpu_count() or 1, global_mem_bytes=0, local_mem_bytes=0, max_work_group_size=1,
            jobs=JOBS, kernel_variant="reference", platform="numpy", driver="",
        )
    ]  # fmt: skip


def _module(backend: str):
    if backend == "opencl":
        from hetslam.accel import opencl_backend as m
    elif backend == "fpga":
        from hetslam.accel import fpga_backend as m
    elif backend == "cuda":
        from hetslam.accel import cuda_backend as m
    else:
        raise AccelJobError(f"unknown accel backend {backend!r}; known: {', '.join(BACKENDS)}")
    return m


def backend_devices(backend: str) -> list[DeviceCapabilities]:
    """Devices one backend finds on this machine ([] when its runtime is absent)."""
    if backend == "numpy":
        return _numpy_devices()
    return _module(backend).devices()


def backend_unavailable_reason(backend: str) -> str | None:
    """None when the backend has a device here, else a sentence saying why not."""
    if backend == "numpy":
        return None
    return _module(backend).unavailable_reason()


def list_devices(backends: tuple[str, ...] | list[str] = BACKENDS) -> list[DeviceCapabilities]:
    out: list[DeviceCapabilities] = []
    for b in backends:
        out.extend(backend_devices(b))
    return out


def run_job(job, backend: str = "numpy", device: str | None = None):
    """Run a NormalizeJob, RansacJob or OrbJob on a backend (and a named device of it; default: its first)."""
    if backend not in BACKENDS:
        raise AccelJobError(f"unknown accel backend {backend!r}; known: {', '.join(BACKENDS)}")
    if not isinstance(job, (NormalizeJob, RansacJob, OrbJob)):
        raise AccelJobError(f"not an accel job: {type(job).__name__} (expected NormalizeJob, RansacJob or OrbJob)")
    if backend == "numpy":
        from hetslam.accel import reference

        if device not in (None, "numpy"):
            raise AccelJobError(f"numpy backend has one device, 'numpy'; got {device!r}")
        if isinstance(job, NormalizeJob):
            return reference.normalize(job)
        return reference.ransac_hf(job) if isinstance(job, RansacJob) else reference.orb_extract(job)
    return _module(backend).run(job, device)
