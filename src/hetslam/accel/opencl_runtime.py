"""OpenCL device set-up, program build and job execution, shared by the opencl and fpga backends.

A DeviceRunner holds one device's context, profiling queue, built program, kernels and reusable
buffers; runners are made once per process and cached (`runner_for`), so a job costs only its
transfers and launches. A lock per runner makes one runner safe to share between threads.
"""

from __future__ import annotations

import threading
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from hetslam.accel.capabilities import DeviceCapabilities
from hetslam.accel.errors import AccelJobError
from hetslam.accel.jobs import (
    MAX_RANSAC_MATCHES, NormalizeJob, NormalizeResult, RansacJob, validate_normalize, validate_ransac,
)  # fmt: skip
from hetslam.accel.kernel_sources import NORMALIZE_WG, opencl_program_source
from hetslam.accel.reference import TH_F, TH_H, canonical_sets, result_from_device

try:  # pyopencl is a dependency, but an installation without an ICD must still import hetslam.accel
    import pyopencl as cl
except ImportError:  # pragma: no cover - exercised only where pyopencl is missing
    cl = None

SELECT_WG = 256  # work-group size of select_best
# select_best keeps each work-item's inlier flags as 32 bits of 8-match blocks (ransac.cl, RV)
assert SELECT_WG * 8 * 32 >= MAX_RANSAC_MATCHES
HYP_WG = 8  # work-items per work-group in hypotheses (one per iteration and model)
SCORE_CHUNK_CPU = 256  # matches per score_hf work-item on CPUs (a few KB of private arrays, in L1)
SCORE_ITEMS_PER_CHUNK = 8  # score_hf splits the iterations into this many blocks per chunk of matches
MAX_POINTS_BYTES = 8192 * 2 * 16  # the largest ransac job's double2 keypoints, both frames
CONSTANT_PTS_FOR_NORMALIZE = 2 * 4096 * 16


RANSAC_KERNELS = ("normalize", "hypotheses", "score_hf", "select_best")  # select_best also writes the masks

UNIT_ROUNDOFF = {"float": 2.0**-24, "double": 2.0**-53}
# Per-term error constants of score_hf's chi2 in SREAL, in units of u (U + 3): see score_bounds.
CHI2_ERR_H = 1024.0
CHI2_ERR_F = 2048.0


@dataclass(frozen=True)
class ScoreBounds:
    """What score_hf and select_best need to bound SREAL scores: per-term chi2 error bounds
    delta_h, delta_f and the relative accumulation error acc_rel (see score_bounds)."""

    delta_h: float
    delta_f: float
    acc_rel: float


def score_bounds(x1: np.ndarray, x2: np.ndarray, sigma: float, score_real: str, score_vector: int,
                 score_vectors: int) -> ScoreBounds:  # fmt: skip
    """Error bounds of score_hf's SREAL scores against the exact (double) ones, per job.

    A hypothesis' score is a sum over matches of per-term scores s(chi2): H's s = max(5.991 - chi2, 0)
    (continuous, 1-Lipschitz: a term at the threshold scores 0), F's s = 5.991 - chi2 for chi2 <=
    3.841, else 0 (a jump of 2.15 at the threshold). So |S~ - S| <= sum over terms of |s(c~) - s(c)|:
    - per term, |c~ - c| <= delta (below); a term whose c~ > th + delta has c > th (both score 0),
      so only the "active" terms c~ <= th + delta count, delta each: H's bound is delta_h * A_h;
    - F's jump: a term can cross 3.841 only when |c~ - 3.841| <= delta_f; score_hf recomputes those
      few terms in double (~3 % of its vectors hold one), so F's bound is delta_f * A_f too;
    - accumulation: score_hf sums each lane's 2 * SNV non-negative terms in SREAL, then log2(SVW)
      levels across the lanes, rounds the partial to float (psc), and select_best adds the chunks
      in double: at most acc_rel * S~, acc_rel = (2 SNV + log2 SVW + 3) u + 2^-24 + 8192 * 2^-53.
    So B = delta * A + acc_rel * S~ (select_best), A counted by score_hf per hypothesis.
    delta, the per-term error of chi2 in SREAL (unit roundoff u): the scoring frame is centred and
    unit-norm (ransac.cl), so with U = max |x - mean| / sigma over both images, inputs and model
    coefficients rounded to SREAL (u each) and an active term's transfer |t| <= U + 3:
    - H: du = N / D - x_dst with N, D three-term dot products of a model row and (u, v, 1), each
      within ~4 u kappa (|t| + 1) |D| (kappa: their conditioning, large where a match lies near
      the hypothesis' horizon D = 0), so |e(du)| <~ 10 u kappa (U + 3) and
      |e(chi2)| <= 2 sqrt(th + 1) (|e(du)| + |e(dv)|) <~ 106 kappa u (U + 3).
    - F: chi2 = (x2' F x1)^2 / |l|^2; the numerator sums terms up to |F| U^2 that cancel to
      d |l| (d the point-line distance): |e(chi2)| <~ 2 sqrt(th) * 6 u (U + 1)^2 |F_lin| / |l|,
      large for a match near the epipole (|l| -> 0).
    kappa is not bounded a priori, so the constants are measured with a margin: the largest
    |c~ - c| / (u U) over every active term (chi2 <= th + 0.1) of every hypothesis of 24 generated
    scenes (lateral motion, and forward motion with the epipole among the matches, KITTI-sized):
    H 26, F 185; over ~600 device jobs the largest per-hypothesis |S~ - S| / B implied H 125 (one
    term of a 0.2-score hypothesis). CHI2_ERR_H = 1024 (8x) and CHI2_ERR_F = 2048 (11x): a
    measured model, not a worst case. The thresholds themselves are rounded to SREAL (<= 3e-7):
    + 1e-6 on each delta. tests/unit/test_accel_float_scoring.py checks |S~ - S| <= B / 4 on every
    hypothesis of generated scenes (forward motion included)."""
    u = UNIT_ROUNDOFF[score_real]
    c1, c2 = x1 - x1.mean(axis=0), x2 - x2.mean(axis=0)
    U = max(float(np.abs(c1).max()), float(np.abs(c2).max())) / sigma
    acc_rel = (2 * score_vectors + int(np.log2(score_vector)) + 3) * u + 2.0**-24 + 8192 * 2.0**-53
    return ScoreBounds(CHI2_ERR_H * u * (U + 3) + 1e-6, CHI2_ERR_F * u * (U + 3) + 1e-6, acc_rel)


def score_layout(dev, score_real: str) -> tuple[int, int]:
    """(matches per vector, vectors per work-item) of score_hf: on a CPU the native SIMD width of
    score_real (PoCL: 16 floats with AVX-512) and SCORE_CHUNK_CPU matches per work-item; on GPUs
    and accelerators scalar work-items (SIMT hardware vectorizes across them) of 4 matches."""
    if device_type_name(dev) != "cpu":
        return 1, 4
    width = int(dev.native_vector_width_float if score_real == "float" else dev.native_vector_width_double)
    width = max(w for w in (1, 2, 4, 8, 16) if w <= max(1, width))
    return width, max(1, SCORE_CHUNK_CPU // width)


def opencl_import_error() -> str | None:
    return None if cl is not None else "pyopencl is not installed"


def device_type_name(dev) -> str:
    t = dev.type
    if t & cl.device_type.ACCELERATOR:
        return "fpga"
    if t & cl.device_type.GPU:
        return "gpu"
    return "cpu"


def all_devices() -> list:
    """Every OpenCL device of every platform ([] when there is no ICD / platform)."""
    if cl is None:
        return []
    try:
        platforms = cl.get_platforms()
    except cl.Error:  # "platform not found": no ICD installed
        return []
    out = []
    for p in platforms:
        try:
            out.extend(p.get_devices())
        except cl.Error:
            continue
    return out


def unique_names(devs: list) -> list[str]:
    """Device names, suffixed '#k' where two devices share a name, so run_job(device=NAME) is unambiguous."""
    names = [d.name.strip() for d in devs]
    seen: dict[str, int] = {}
    out = []
    for nm in names:
        k = seen.get(nm, 0)
        seen[nm] = k + 1
        out.append(nm if names.count(nm) == 1 else f"{nm}#{k}")
    return out


def has_fp64(dev) -> bool:
    return "cl_khr_fp64" in dev.extensions or dev.double_fp_config != 0


def capabilities(dev, name: str, backend: str, variant: str) -> DeviceCapabilities:
    jobs = ("normalize", "ransac_hf") if has_fp64(dev) else ("normalize",)
    return DeviceCapabilities(
        backend=backend, name=name, type=device_type_name(dev), vendor=dev.vendor.strip(),
        compute_units=int(dev.max_compute_units), global_mem_bytes=int(dev.global_mem_size),
        local_mem_bytes=int(dev.local_mem_size), max_work_group_size=int(dev.max_work_group_size),
        jobs=jobs, kernel_variant=variant, platform=dev.platform.name.strip(), driver=dev.driver_version.strip(),
    )  # fmt: skip


@dataclass
class DeviceRunner:
    """One OpenCL device, set up once: context, queue, program, kernels, buffers."""

    device: object
    caps: DeviceCapabilities
    fpga: bool = False
    binary: bytes | None = None  # an offline-compiled program (.aocx, or a PoCL binary in tests)
    score_real: str = "float"  # precision of score_hf (models are solved, and the best re-scored, in double)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self):
        dev = self.device
        if self.fpga and int(dev.max_work_group_size) < NORMALIZE_WG:
            raise AccelJobError(f"{self.caps.name}: max work-group size {dev.max_work_group_size} < {NORMALIZE_WG}")
        self.with_ransac = has_fp64(dev)
        self.ctx = cl.Context([dev])
        self.queue = cl.CommandQueue(self.ctx, dev, properties=cl.command_queue_properties.PROFILING_ENABLE)
        self.constant_ransac = int(dev.max_constant_buffer_size) >= MAX_POINTS_BYTES
        self.constant_normalize = int(dev.max_constant_buffer_size) >= CONSTANT_PTS_FOR_NORMALIZE
        self.score_vector, self.score_vectors = score_layout(dev, self.score_real)
        self.score_chunk = self.score_vector * self.score_vectors
        # one program; the ransac part reads points through __constant only where even the largest job fits
        self.source = opencl_program_source(
            fpga=self.fpga, with_ransac=self.with_ransac,
            constant_points=self.constant_ransac if self.with_ransac else self.constant_normalize,
            score_real=self.score_real, score_vector=self.score_vector, score_vectors=self.score_vectors,
            select_wg=SELECT_WG,
        )  # fmt: skip
        if self.binary is not None:
            prg = cl.Program(self.ctx, [dev], [self.binary])
        else:
            prg = cl.Program(self.ctx, self.source)
        try:
            with warnings.catch_warnings():
                if self.fpga:  # non-Intel compilers warn about num_simd_work_items: expected, not news
                    warnings.simplefilter("ignore", cl.CompilerWarning)
                self.program = prg.build(options=["-cl-std=CL1.2"])
        except cl.Error as exc:
            raise AccelJobError(f"{self.caps.name}: OpenCL program build failed: {exc}") from exc
        self.k_norm = cl.Kernel(self.program, "normalize_frames")
        self.k_norm.set_scalar_arg_dtypes([None, np.int32, np.int32, None, None, None, None])
        if self.with_ransac:
            self.k_norm_d = cl.Kernel(self.program, "normalize_frames_d")
            self.k_norm_d.set_scalar_arg_dtypes([None, np.int32, np.int32, None, None, None, None])
            self.k_hyp = cl.Kernel(self.program, "hypotheses")
            self.k_hyp.set_scalar_arg_dtypes([None, np.int32, None, None, np.int32, np.float64, None, None, None, None])
            self.k_score = cl.Kernel(self.program, "score_hf")
            f8 = np.float64
            self.k_score.set_scalar_arg_dtypes(
                [None, np.int32, None, f8, None, None, np.int32, np.int32, f8, f8, f8, f8, f8, None, None]
            )
            self.k_select = cl.Kernel(self.program, "select_best")
            self.k_select.set_scalar_arg_dtypes(
                [None, None, np.int32, None, np.int32, None, None, np.int32, None, f8, None, f8, f8, f8, None]
            )
            self.is_cpu = device_type_name(dev) == "cpu"
        self._buffers: dict[str, tuple[int, object]] = {}
        self._subs: dict[tuple, tuple] = {}  # sub-buffers, each with the buffer it views (kept alive)
        self._up: np.ndarray | None = None
        self.align = max(int(dev.mem_base_addr_align) // 8, 16)  # bytes

    def program_binary(self) -> bytes:
        """The built program as the device's binary (what the fpga backend can load)."""
        return self.program.get_info(cl.program_info.BINARIES)[0]

    def _buffer(self, key: str, nbytes: int):
        """A reusable device buffer of at least nbytes (grown, never shrunk)."""
        have = self._buffers.get(key)
        if have is None or have[0] < nbytes:
            size = max(nbytes, 64)
            have = (size, cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, size))
            self._buffers[key] = have
        return have[1]

    def _staging(self, nbytes: int) -> np.ndarray:
        """The reusable host array a ransac job's upload is assembled in (each job ends with a
        blocking read, so no copy from it is pending when the next job writes it)."""
        if self._up is None or self._up.nbytes < nbytes:
            self._up = np.empty(max(nbytes, 64 * 1024), dtype=np.uint8)
        return self._up[:nbytes]

    def _sub_buffer(self, buf, origin: int, size: int):
        """size bytes of buf from byte origin (a multiple of the base address alignment), cached."""
        key = (id(buf), origin, size)
        sub = self._subs.get(key)
        if sub is None:
            if len(self._subs) > 64:
                self._subs.clear()
            sub = self._subs[key] = (buf, buf.get_sub_region(origin, size))
        return sub[1]

    def _local_bytes(self, n: int, itemsize: int) -> int:
        need = (n + NORMALIZE_WG) * itemsize
        if need > int(self.device.local_mem_size):
            raise AccelJobError(
                f"{self.caps.name}: {n} points need {need} bytes of local memory, the device has {self.device.local_mem_size}"
            )
        return need

    @staticmethod
    def _kernel_ms(events) -> float:
        return sum((e.profile.end - e.profile.start) for e in events) * 1e-6

    def normalize(self, job: NormalizeJob) -> NormalizeResult:
        p1, p2 = validate_normalize(job)
        n1, n2 = p1.shape[0], 0 if p2 is None else p2.shape[0]
        pts = (p1 if p2 is None else np.vstack([p1, p2])).astype(np.float32)
        frames = 1 if p2 is None else 2
        with self.lock:
            q = self.queue
            b_in = self._buffer("n_in", pts.nbytes)
            b_out = self._buffer("n_out", pts.nbytes)
            b_par = self._buffer("n_par", 8 * 4)
            cl.enqueue_copy(q, b_in, pts, is_blocking=False)
            self._local_bytes(max(n1, n2), 8)
            self.k_norm.set_args(b_in, n1, n2, b_out, b_par, cl.LocalMemory(max(n1, n2, 1) * 8), cl.LocalMemory(NORMALIZE_WG * 8))
            ev = cl.enqueue_nd_range_kernel(q, self.k_norm, (frames * NORMALIZE_WG,), (NORMALIZE_WG,))
            out = np.empty_like(pts)
            par = np.empty(8, dtype=np.float32)
            cl.enqueue_copy(q, out, b_out, is_blocking=False)
            cl.enqueue_copy(q, par, b_par, is_blocking=True)
            kms = self._kernel_ms([ev])
        par = par.astype(np.float64)

        def tmat(p):
            return np.array([[p[2], 0.0, -p[0] * p[2]], [0.0, p[3], -p[1] * p[3]], [0.0, 0.0, 1.0]])

        out = out.astype(np.float64)
        return NormalizeResult(
            points1n=out[:n1], points2n=None if p2 is None else out[n1:], T1=tmat(par[:4]),
            T2=None if p2 is None else tmat(par[4:]), backend=self.caps.backend, kernel_ms=kms,
        )  # fmt: skip

    def ransac(self, job: RansacJob):
        if not self.with_ransac:
            raise AccelJobError(f"{self.caps.name}: ransac_hf needs double precision (cl_khr_fp64), which this device lacks")
        x1, x2, sets, sigma = validate_ransac(job)
        n, it = x1.shape[0], sets.shape[0]
        self._local_bytes(n, 16)
        # one upload: both frames' points (float64, (x, y) interleaved) then, at the device's base
        # address alignment, the canonical sets (int32); the sets reach the kernel as a sub-buffer
        sets_at = -(-32 * n // self.align) * self.align
        csets = canonical_sets(sets)
        nchunks = -(-n // self.score_chunk)
        hyp_per_item = -(-it // SCORE_ITEMS_PER_CHUNK)
        nblocks = -(-it // hyp_per_item)
        sreal = 4 if self.score_real == "float" else 8
        n_out = 4 * it + 29  # doubles (scores, counts, best iterations and models), then 2 n mask bytes
        bnd_at = 8 * n_out + -(-2 * n // 8) * 8  # then the score bounds (2 it doubles)
        result = np.empty(bnd_at + 16 * it, dtype=np.uint8)
        sb = score_bounds(x1, x2, sigma, self.score_real, self.score_vector, self.score_vectors)
        with self.lock:
            up = self._staging(sets_at + 32 * it)  # shared by the runner's jobs: written under the lock
            pts = up[: 32 * n].view(np.float64).reshape(2 * n, 2)
            pts[:n] = x1
            pts[n:] = x2
            up[sets_at : sets_at + 32 * it].view(np.int32).reshape(it, 8)[:] = csets
            q = self.queue
            b_in = self._buffer("r_in", up.nbytes)
            b_pts = self._sub_buffer(b_in, 0, 32 * n)  # only the points: a __constant argument where it fits
            b_sets = self._sub_buffer(b_in, sets_at, 32 * it)
            b_pn = self._buffer("r_pn", 32 * n)
            b_par = self._buffer("r_par", 8 * 8)
            b_md = self._buffer("r_models_d", it * 27 * 8)
            b_ms = self._buffer("r_models_s", it * 27 * sreal)
            b_mu = self._buffer("r_models_u", it * 27 * 8)
            b_valid = self._buffer("r_valid", it * 2 * 4)
            b_psc = self._buffer("r_psc", it * nchunks * 2 * 4)
            b_pcnt = self._buffer("r_pcnt", it * nchunks * 4 * 4)
            b_out = self._buffer("r_out", result.nbytes)
            cl.enqueue_copy(q, b_in, up, is_blocking=False)
            self.k_norm_d.set_args(b_pts, n, n, b_pn, b_par, cl.LocalMemory(n * 16), cl.LocalMemory(NORMALIZE_WG * 16))
            evs = [cl.enqueue_nd_range_kernel(q, self.k_norm_d, (2 * NORMALIZE_WG,), (NORMALIZE_WG,))]
            self.k_hyp.set_args(b_pn, n, b_par, b_sets, it, sigma, b_md, b_ms, b_mu, b_valid)
            evs.append(cl.enqueue_nd_range_kernel(q, self.k_hyp, (2 * -(-it // HYP_WG) * HYP_WG,), (HYP_WG,)))
            inv_sigma = 1.0 / sigma
            th_h_act, th_f_act = TH_H + sb.delta_h, TH_F + sb.delta_f  # active terms (score_bounds)
            self.k_score.set_args(
                b_pts, n, b_par, inv_sigma, b_ms, b_mu, it, hyp_per_item, th_h_act, th_f_act, TH_F - sb.delta_f, sb.delta_h,
                sb.delta_f, b_psc, b_pcnt,
            )
            local = (1, 1) if self.is_cpu else None  # CPUs: one work-item per work-group, vectors inside
            evs.append(cl.enqueue_nd_range_kernel(q, self.k_score, (nchunks, nblocks), local))
            self.k_select.set_args(
                b_psc, b_pcnt, nchunks, b_valid, it, b_md, b_pts, n, b_par, inv_sigma, b_mu, sb.delta_h, sb.delta_f,
                sb.acc_rel, b_out,
            )  # fmt: skip
            evs.append(cl.enqueue_nd_range_kernel(q, self.k_select, (SELECT_WG,), (SELECT_WG,)))
            cl.enqueue_copy(q, result, b_out, is_blocking=True)
            per_kernel = [self._kernel_ms([e]) for e in evs]  # each event's profile read once (~3 us a read)
            kms = sum(per_kernel)
            self.last_kernel_ms = dict(zip(RANSAC_KERNELS, per_kernel))
        out = result[: 8 * n_out].view(np.float64)
        self.last_score_bounds = result[bnd_at:].view(np.float64).reshape(2, it)  # (H, F) per iteration
        return result_from_device(x1, sets, out, result[8 * n_out : 8 * n_out + 2 * n], self.caps.backend, kms)


_RUNNERS: dict[tuple, DeviceRunner] = {}
_RUNNERS_LOCK = threading.Lock()


def runner_for(key: tuple, make) -> DeviceRunner:
    """The cached runner for key, made (device set-up + program build) on first use only."""
    with _RUNNERS_LOCK:
        r = _RUNNERS.get(key)
        if r is None:
            t0 = time.perf_counter()
            r = make()
            r.setup_s = time.perf_counter() - t0
            _RUNNERS[key] = r
        return r


def run_on(runner: DeviceRunner, job):
    if isinstance(job, NormalizeJob):
        return runner.normalize(job)
    if isinstance(job, RansacJob):
        return runner.ransac(job)
    raise AccelJobError(f"not an accel job: {type(job).__name__}")
