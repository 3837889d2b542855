"""The fpga backend: an OpenCL ACCELERATOR device (Intel FPGA SDK for OpenCL) running an
offline-compiled program binary (.aocx), built from the same .cl sources with the FPGA variant's
attributes (reqd_work_group_size, num_simd_work_items).

Configuration (the accel-worker config passes these; environment variables are the defaults):
  binary    HETSLAM_FPGA_BINARY   path of the program binary to load (required on a real FPGA:
                                  an FPGA cannot compile OpenCL C at run time)
  emulate   HETSLAM_FPGA_EMULATE  "1": with no ACCELERATOR device, offer the first working CPU
                                  OpenCL device (PoCL; opencl_probe) as the FPGA's emulator, running the FPGA variant
                                  (from the binary when one is configured, else built from source)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from hetslam.accel.capabilities import DeviceCapabilities
from hetslam.accel.errors import AccelJobError
from hetslam.accel.opencl_runtime import DeviceRunner, all_devices, capabilities, cl, opencl_import_error, run_on, runner_for, unique_names

BACKEND = "fpga"
VARIANT = "fpga"
EMULATOR_PREFIX = "emulator:"


@dataclass(frozen=True)
class FpgaConfig:
    binary: str | None = None
    emulate: bool = False


_CONFIG: FpgaConfig | None = None


def configure(binary: str | os.PathLike | None = None, emulate: bool = False) -> None:
    """Set the program binary and emulation for this process (overrides the environment)."""
    global _CONFIG
    _CONFIG = FpgaConfig(None if binary is None else str(binary), bool(emulate))


def config() -> FpgaConfig:
    if _CONFIG is not None:
        return _CONFIG
    return FpgaConfig(os.environ.get("HETSLAM_FPGA_BINARY") or None, os.environ.get("HETSLAM_FPGA_EMULATE") == "1")


def _named() -> list[tuple[str, object, bool]]:
    """(name, device, emulated) of the ACCELERATOR devices, or of the emulator where configured."""
    devs = all_devices()
    acc = [d for d in devs if d.type & cl.device_type.ACCELERATOR] if cl is not None else []
    if acc:
        return [(nm, d, False) for nm, d in zip(unique_names(acc), acc)]
    if config().emulate:
        cpus = [d for d in devs if d.type & cl.device_type.CPU]
        if cpus:
            return [(EMULATOR_PREFIX + cpus[0].name.strip(), cpus[0], True)]
    return []


def devices() -> list[DeviceCapabilities]:
    return [capabilities(d, nm, BACKEND, VARIANT + ("-emulated" if emu else "")) for nm, d, emu in _named()]


def unavailable_reason() -> str | None:
    err = opencl_import_error()
    if err:
        return err
    if _named():
        return None
    if config().emulate:
        from hetslam.accel import opencl_backend

        why = opencl_backend.unavailable_reason() or "the OpenCL devices that work are not CPUs"
        return f"no OpenCL ACCELERATOR (FPGA) device found, and no working CPU OpenCL device to emulate one on: {why}"
    return "no OpenCL ACCELERATOR (FPGA) device found; set HETSLAM_FPGA_EMULATE=1 to run the FPGA variant on PoCL"


def _read_binary(path: str) -> bytes:
    p = Path(path)
    if not p.is_file():
        raise AccelJobError(f"fpga backend: program binary {path} does not exist")
    data = p.read_bytes()
    if not data:
        raise AccelJobError(f"fpga backend: program binary {path} is empty")
    return data


def get_runner(device: str | None = None) -> DeviceRunner:
    named = _named()
    if not named:
        raise AccelJobError(f"fpga backend: {unavailable_reason()}")
    if device is None:
        name, dev, emu = named[0]
    else:
        match = [t for t in named if t[0] == device]
        if not match:
            raise AccelJobError(f"fpga backend: no device named {device!r}; found {[t[0] for t in named]}")
        name, dev, emu = match[0]
    cfg = config()
    if cfg.binary is None and not emu:
        raise AccelJobError(f"fpga backend: {name} needs an offline-compiled program binary (set HETSLAM_FPGA_BINARY)")
    binary = None if cfg.binary is None else _read_binary(cfg.binary)
    caps = capabilities(dev, name, BACKEND, VARIANT + ("-emulated" if emu else ""))

    def make():
        try:
            return DeviceRunner(dev, caps, fpga=True, binary=binary)
        except cl.Error as exc:
            raise AccelJobError(f"fpga backend: cannot load program binary {cfg.binary} on {name}: {exc}") from exc

    return runner_for((BACKEND, name, cfg.binary), make)


def build_emulator_binary(path: str | os.PathLike) -> Path:
    """Build the FPGA variant from source on the first CPU OpenCL device and write its program
    binary to path: what `aoc` would produce offline for a real board, produced here by PoCL so the
    binary-loading path can be exercised without an FPGA."""
    cpus = [d for d in all_devices() if d.type & cl.device_type.CPU] if cl is not None else []
    if not cpus:
        raise AccelJobError("fpga backend: no CPU OpenCL device to build an emulator binary with")
    caps = capabilities(cpus[0], EMULATOR_PREFIX + cpus[0].name.strip(), BACKEND, VARIANT + "-emulated")
    r = runner_for((BACKEND, caps.name, None, "source"), lambda: DeviceRunner(cpus[0], caps, fpga=True))
    out = Path(path)
    out.write_bytes(r.program_binary())
    return out


def run(job, device: str | None = None):
    return run_on(get_runner(device), job)
