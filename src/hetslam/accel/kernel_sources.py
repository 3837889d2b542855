"""Kernel sources (.cl / .cu files under kernels/) and how they are assembled into one program."""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

# package data (hetslam/accel/kernels/*.cl|*.cu), read through importlib.resources so an installed
# wheel finds them as a checkout does
KERNELS = resources.files("hetslam.accel") / "kernels"
NORMALIZE_WG = 256  # work-group size of the normalize kernels (power of two)
FPGA_SIMD = 4  # num_simd_work_items of the FPGA variant (divides NORMALIZE_WG)


@lru_cache(maxsize=None)
def kernel_text(name: str) -> str:
    return (KERNELS / name).read_text()


def _defines(d: dict) -> str:
    return "".join(f"#define {k} {v}\n" for k, v in d.items())


def opencl_program_source(*, fpga: bool, with_ransac: bool, constant_points: bool, score_real: str,
                          score_vector: int, score_vectors: int, select_wg: int, hyp_lanes: int = 1) -> str:  # fmt: skip
    """One OpenCL program for one device: the float normalize job kernel (the paper's), and where the
    device has fp64 the double normalize used inside ransac_hf plus the ransac kernels.

    Same sources for every device type; `fpga` only adds the Intel FPGA SDK attributes (and is what
    an offline .aocx compile of this source would be built with). score_real is the precision of the
    per-match scoring ("float" or "double"), score_vector the matches per explicit vector in
    score_hf (1 on SIMT GPUs, the native SIMD width on CPUs), score_vectors the vectors per
    work-item; hyp_lanes > 1 adds ransac_lanes.cl's hypotheses_lanes kernel (that many iterations
    per work-item in double vector lanes: CPUs)."""
    space = "__constant" if constant_points else "__global"
    common = {"NWG": NORMALIZE_WG, "PTS_SPACE": space}
    if fpga:
        common.update({"FPGA_VARIANT": 1, "NSIMD": FPGA_SIMD})
    parts = [_defines(common)]
    parts.append(_defines({"NREAL": "float", "NREAL2": "float2", "NORMALIZE_KERNEL": "normalize_frames"}))
    parts.append(kernel_text("normalize.cl"))
    if with_ransac:
        parts.append("#pragma OPENCL EXTENSION cl_khr_fp64 : enable\n")
        parts.append("#undef NREAL\n#undef NREAL2\n#undef NORMALIZE_KERNEL\n")
        parts.append(_defines({"NREAL": "double", "NREAL2": "double2", "NORMALIZE_KERNEL": "normalize_frames_d"}))
        parts.append(kernel_text("normalize.cl"))
        if score_real not in ("float", "double"):
            raise ValueError(f"score_real must be 'float' or 'double', not {score_real!r}")
        if score_vector not in (1, 2, 4, 8, 16):
            raise ValueError(f"score_vector must be 1, 2, 4, 8 or 16, not {score_vector}")
        sint = "int" if score_real == "float" else "long"
        parts.append(_defines({"HF_FN": "inline", "SREAL": score_real, "SINT": sint, "SVW": score_vector,
                               "SNV": score_vectors, "BWG": select_wg}))  # fmt: skip
        parts.append(kernel_text("hf_math.cl"))
        parts.append(kernel_text("ransac.cl"))
        if hyp_lanes > 1:
            if hyp_lanes not in (2, 4, 8, 16):
                raise ValueError(f"hyp_lanes must be 1, 2, 4, 8 or 16, not {hyp_lanes}")
            parts.append(_defines({"HVW": hyp_lanes, "HV": f"double{hyp_lanes}", "HM": f"long{hyp_lanes}"}))
            parts.append(kernel_text("ransac_lanes.cl"))
    return "\n".join(parts)


def cuda_program_source(score_real: str, score_wg: int, select_wg: int, normalize_wg: int = NORMALIZE_WG) -> str:
    d = {"HF_FN": "__device__ inline", "SREAL": score_real, "SWG": score_wg, "BWG": select_wg, "NWG": normalize_wg}
    return _defines(d) + kernel_text("hf_math.cl") + "\n" + kernel_text("ransac_hf.cu")
