"""The opencl backend: every OpenCL device (CPU, GPU, accelerator) with the generic kernel variant,
built from the .cl sources at first use (PoCL on this machine's CPU). Only devices that built and
ran the discovery probe's kernel count (opencl_probe); the others are listed by unusable()."""

from __future__ import annotations

from hetslam.accel.capabilities import DeviceCapabilities
from hetslam.accel.errors import AccelJobError
from hetslam.accel.opencl_probe import device_verdicts
from hetslam.accel.opencl_runtime import (
    DeviceRunner, all_devices, capabilities, device_type_name, opencl_import_error, run_on, runner_for, unique_names,
)  # fmt: skip

BACKEND = "opencl"
VARIANT = "generic"


def _named() -> list[tuple[str, object]]:
    devs = all_devices()
    return list(zip(unique_names(devs), devs))


def devices() -> list[DeviceCapabilities]:
    return [capabilities(d, name, BACKEND, VARIANT) for name, d in _named()]


def unusable() -> list[dict]:
    """The listed devices that failed the discovery probe (opencl_probe), with why and what to do."""
    return [
        {"name": d.name.strip(), "type": device_type_name(d), "platform": d.platform.name.strip(),
         "driver": d.driver_version.strip(), "advice": v.advice, "error": v.error}
        for d, v in device_verdicts() if not v.usable
    ]  # fmt: skip


def unavailable_reason() -> str | None:
    err = opencl_import_error()
    if err:
        return err
    if all_devices():
        return None
    bad = unusable()
    if not bad:
        return "no OpenCL platform/device found (for a CPU device: apt-get install pocl-opencl-icd, or pip's pocl-binary-distribution)"
    return "; ".join(f"{b['name']} (driver {b['driver']}): {b['advice']}" for b in bad)


def get_runner(device: str | None = None, score_real: str = "double") -> DeviceRunner:
    named = _named()
    if not named:
        raise AccelJobError(f"opencl backend: {unavailable_reason()}")
    if device is None:
        name, dev = named[0]
    else:
        match = [(nm, d) for nm, d in named if nm == device]
        if not match:
            raise AccelJobError(f"opencl backend: no device named {device!r}; found {[nm for nm, _ in named]}")
        name, dev = match[0]
    return runner_for(
        (BACKEND, name, score_real),
        lambda: DeviceRunner(dev, capabilities(dev, name, BACKEND, VARIANT), fpga=False, score_real=score_real),
    )


def run(job, device: str | None = None):
    return run_on(get_runner(device), job)
