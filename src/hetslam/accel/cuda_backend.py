"""The cuda backend: CuPy (optional extra `cuda`) with kernels equivalent to the OpenCL ones
(kernels/ransac_hf.cu + the shared kernels/hf_math.cl). Where CuPy or an NVIDIA GPU is missing it
reports no devices and says why; nothing else in hetslam depends on it."""

from __future__ import annotations

import threading

import numpy as np

from hetslam.accel.capabilities import DeviceCapabilities
from hetslam.accel.errors import AccelJobError
from hetslam.accel.jobs import NormalizeJob, NormalizeResult, OrbJob, RansacJob, validate_normalize, validate_orb, validate_ransac
from hetslam.accel.kernel_sources import NORMALIZE_WG, cuda_program_source
from hetslam.accel.reference import canonical_sets, result_from_device

BACKEND = "cuda"
SCORE_WG = 128
SELECT_WG = 256
HYP_BLOCK = 64
KERNELS = ("normalize_frames", "normalize_frames_d", "hypotheses", "score_hf", "select_best")


def _cupy():
    try:
        import cupy
    except ImportError:
        return None, "CuPy is not installed (pip install 'hetslam[cuda]')"
    except Exception as exc:  # a broken CUDA install raises other errors at import
        return None, f"CuPy failed to import: {exc}"
    try:
        count = cupy.cuda.runtime.getDeviceCount()
    except Exception as exc:
        return None, f"no usable NVIDIA GPU / driver: {exc}"
    if count == 0:
        return None, "no NVIDIA GPU found"
    return cupy, None


def unavailable_reason() -> str | None:
    return _cupy()[1]


def devices() -> list[DeviceCapabilities]:
    cp, _ = _cupy()
    if cp is None:
        return []
    out = []
    for i in range(cp.cuda.runtime.getDeviceCount()):
        p = cp.cuda.runtime.getDeviceProperties(i)
        name = p["name"].decode() if isinstance(p["name"], bytes) else str(p["name"])
        out.append(DeviceCapabilities(
            backend=BACKEND, name=f"{name}#{i}", type="gpu", vendor="NVIDIA", compute_units=int(p["multiProcessorCount"]),
            global_mem_bytes=int(p["totalGlobalMem"]), local_mem_bytes=int(p["sharedMemPerBlock"]),
            max_work_group_size=int(p["maxThreadsPerBlock"]), jobs=("normalize", "ransac_hf"), kernel_variant="cuda",
            platform="CUDA", driver=str(cp.cuda.runtime.driverGetVersion()),
        ))  # fmt: skip
    return out


class CudaRunner:
    """One GPU: the compiled module and its kernels, made once per process."""

    def __init__(self, cp, index: int, caps: DeviceCapabilities):
        self.cp, self.index, self.caps = cp, index, caps
        self.lock = threading.Lock()
        with cp.cuda.Device(index):
            src = cuda_program_source("double", SCORE_WG, SELECT_WG)
            self.module = cp.RawModule(code=src, options=("-std=c++14",), name_expressions=None)
            self.k = {name: self.module.get_function(name) for name in KERNELS}
            self.stream = cp.cuda.Stream(non_blocking=True)

    def _elapsed_ms(self, start, end) -> float:
        end.synchronize()
        return float(self.cp.cuda.get_elapsed_time(start, end))

    def normalize(self, job: NormalizeJob) -> NormalizeResult:
        cp = self.cp
        p1, p2 = validate_normalize(job)
        n1, n2 = p1.shape[0], 0 if p2 is None else p2.shape[0]
        pts = (p1 if p2 is None else np.vstack([p1, p2])).astype(np.float32)
        frames = 1 if p2 is None else 2
        with self.lock, cp.cuda.Device(self.index), self.stream:
            d_in = cp.asarray(pts)
            d_out = cp.empty_like(d_in)
            d_par = cp.empty(8, dtype=cp.float32)
            start, end = cp.cuda.Event(), cp.cuda.Event()
            start.record()
            shmem = (2 * max(n1, n2) + 2 * NORMALIZE_WG) * 4
            self.k["normalize_frames"]((frames,), (NORMALIZE_WG,), (d_in, np.int32(n1), np.int32(n2), d_out, d_par), shared_mem=shmem)
            end.record()
            out, par = cp.asnumpy(d_out).astype(np.float64), cp.asnumpy(d_par).astype(np.float64)
            kms = self._elapsed_ms(start, end)

        def tmat(p):
            return np.array([[p[2], 0.0, -p[0] * p[2]], [0.0, p[3], -p[1] * p[3]], [0.0, 0.0, 1.0]])

        return NormalizeResult(out[:n1], None if p2 is None else out[n1:], tmat(par[:4]),
                               None if p2 is None else tmat(par[4:]), backend=BACKEND, kernel_ms=kms)  # fmt: skip

    def ransac(self, job: RansacJob):
        cp = self.cp
        x1, x2, sets, sigma = validate_ransac(job)
        n, it = x1.shape[0], sets.shape[0]
        shmem = (2 * n + 2 * NORMALIZE_WG) * 8
        if shmem > self.caps.local_mem_bytes:
            raise AccelJobError(f"{self.caps.name}: {n} matches need {shmem} bytes of shared memory, the GPU has {self.caps.local_mem_bytes}")
        with self.lock, cp.cuda.Device(self.index), self.stream:
            d_pts = cp.asarray(np.vstack([x1, x2]))
            d_sets = cp.asarray(canonical_sets(sets).astype(np.int32))
            d_pn = cp.empty_like(d_pts)
            d_par = cp.empty(8, dtype=cp.float64)
            d_models = cp.empty(27 * it, dtype=cp.float64)
            d_valid = cp.empty(2 * it, dtype=cp.int32)
            d_out = cp.empty(4 * it + 29, dtype=cp.float64)
            d_masks = cp.empty(2 * n, dtype=cp.uint8)
            start, end = cp.cuda.Event(), cp.cuda.Event()
            start.record()
            self.k["normalize_frames_d"]((2,), (NORMALIZE_WG,), (d_pts, np.int32(n), np.int32(n), d_pn, d_par), shared_mem=shmem)
            self.k["hypotheses"](((it + HYP_BLOCK - 1) // HYP_BLOCK,), (HYP_BLOCK,), (d_pn, np.int32(n), d_par, d_sets, np.int32(it), d_models, d_valid))
            inv_s2 = np.float64(1.0 / (sigma * sigma))
            self.k["score_hf"]((it,), (SCORE_WG,), (d_pts, np.int32(n), d_models, d_valid, inv_s2, np.int32(it), d_out))
            self.k["select_best"]((1,), (SELECT_WG,), (d_pts, np.int32(n), d_models, inv_s2, np.int32(it), d_out, d_masks))
            end.record()
            out, masks = cp.asnumpy(d_out), cp.asnumpy(d_masks)
            kms = self._elapsed_ms(start, end)
        return result_from_device(x1, sets, out, masks, BACKEND, kms)


_RUNNERS: dict[str, CudaRunner] = {}
_LOCK = threading.Lock()


def get_runner(device: str | None = None) -> CudaRunner:
    cp, why = _cupy()
    if cp is None:
        raise AccelJobError(f"cuda backend: {why}")
    devs = devices()
    if device is None:
        index, caps = 0, devs[0]
    else:
        match = [(i, c) for i, c in enumerate(devs) if c.name == device]
        if not match:
            raise AccelJobError(f"cuda backend: no device named {device!r}; found {[c.name for c in devs]}")
        index, caps = match[0]
    with _LOCK:
        if caps.name not in _RUNNERS:
            _RUNNERS[caps.name] = CudaRunner(cp, index, caps)
        return _RUNNERS[caps.name]


def run(job, device: str | None = None):
    if isinstance(job, OrbJob):
        validate_orb(job)  # a bad job gets the same error as on every backend, GPU or not
    r = get_runner(device)
    if isinstance(job, NormalizeJob):
        return r.normalize(job)
    if isinstance(job, RansacJob):
        return r.ransac(job)
    if isinstance(job, OrbJob):
        raise AccelJobError(f"{r.caps.name}: orb_extract is not served by this device (its capabilities do not list it)")
    raise AccelJobError(f"not an accel job: {type(job).__name__}")
