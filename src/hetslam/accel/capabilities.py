"""What a device can do, as a worker advertises it."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class DeviceCapabilities:
    backend: str  # numpy | opencl | fpga | cuda
    name: str  # device name, unique within its backend (what run_job(device=...) takes)
    type: str  # cpu | gpu | fpga
    vendor: str
    compute_units: int
    global_mem_bytes: int
    local_mem_bytes: int
    max_work_group_size: int
    jobs: tuple[str, ...]  # ops it serves: normalize, ransac_hf, orb_extract
    kernel_variant: str  # "reference" (numpy), "generic" (OpenCL source), "fpga" (attributed source / binary), "cuda"
    platform: str = ""
    driver: str = ""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["jobs"] = list(self.jobs)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "DeviceCapabilities":
        d = dict(d)
        d["jobs"] = tuple(d.get("jobs", ()))
        return cls(**d)
