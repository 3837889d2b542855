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
    NormalizeJob, NormalizeResult, OrbJob, RansacInputs, RansacJob, check_ransac_scene, ransac_sets, validate_normalize,
    validate_orb, validate_ransac_inputs,
)  # fmt: skip
from hetslam.accel.kernel_sources import NORMALIZE_WG, opencl_program_source
from hetslam.accel.reference import canonical_sets, result_from_device

try:  # pyopencl is a dependency, but an installation without an ICD must still import hetslam.accel
    import pyopencl as cl
except ImportError:  # pragma: no cover - exercised only where pyopencl is missing
    cl = None

SELECT_WG = 256  # work-group size of select_best
HYP_WG = 8  # work-items per work-group in hypotheses (one per iteration and model)
SCORE_CHUNK_CPU = 256  # matches per score_hf work-item on CPUs (a few KB of private arrays, in L1)
SCORE_ITEMS_PER_CHUNK = 8  # score_hf splits the iterations into this many blocks per chunk of matches
MAX_POINTS_BYTES = 8192 * 2 * 16  # the largest ransac job's double2 keypoints, both frames
CONSTANT_PTS_FOR_NORMALIZE = 2 * 4096 * 16


_START = cl.profiling_info.START if cl is not None else None
_END = cl.profiling_info.END if cl is not None else None
RANSAC_KERNELS = ("normalize", "hypotheses", "score_hf", "select_best")  # select_best also writes the masks


def score_layout(dev, score_real: str) -> tuple[int, int]:
    """(matches per vector, vectors per work-item) of score_hf: on a CPU the native SIMD width of
    score_real (PoCL: 16 floats with AVX-512) and SCORE_CHUNK_CPU matches per work-item; on GPUs
    and accelerators scalar work-items (SIMT hardware vectorizes across them) of 4 matches."""
    if device_type_name(dev) != "cpu":
        return 1, 4
    width = int(dev.native_vector_width_float if score_real == "float" else dev.native_vector_width_double)
    width = max(w for w in (1, 2, 4, 8, 16) if w <= max(1, width))
    return width, max(1, SCORE_CHUNK_CPU // width)


def hypothesis_lanes(dev) -> int:
    """Iterations per work-item of the hypotheses kernel: on a CPU with double SIMD its native
    double vector width (ransac_lanes.cl; 8 with AVX-512, 4 with AVX2), elsewhere 1 (the scalar
    kernel: SIMT GPUs run work-items in lanes themselves, an FPGA build keeps the paper's kernels)."""
    if device_type_name(dev) != "cpu":
        return 1
    width = int(dev.native_vector_width_double)
    return max([w for w in (1, 2, 4, 8, 16) if w <= max(1, width)])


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
    score_real: str = "double"  # precision of the per-match scoring (models are always solved in double)
    hyp_lanes: int | None = None  # iterations per hypotheses work-item (None: hypothesis_lanes(device))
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
        if self.hyp_lanes is None:
            self.hyp_lanes = 1 if self.fpga or self.binary is not None else hypothesis_lanes(dev)
        self.score_chunk = self.score_vector * self.score_vectors
        # one program; the ransac part reads points through __constant only where even the largest job fits
        self.source = opencl_program_source(
            fpga=self.fpga, with_ransac=self.with_ransac,
            constant_points=self.constant_ransac if self.with_ransac else self.constant_normalize,
            score_real=self.score_real, score_vector=self.score_vector, score_vectors=self.score_vectors,
            select_wg=SELECT_WG, hyp_lanes=self.hyp_lanes if self.with_ransac else 1,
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
            self.k_hyp = cl.Kernel(self.program, "hypotheses" if self.hyp_lanes == 1 else "hypotheses_lanes")
            self.k_hyp.set_scalar_arg_dtypes([None, np.int32, None, None, np.int32, np.float64, None, None, None])
            self.k_score = cl.Kernel(self.program, "score_hf")
            self.k_score.set_scalar_arg_dtypes([None, np.int32, None, np.float64, None, np.int32, np.int32, None, None])
            self.k_select = cl.Kernel(self.program, "select_best")
            self.k_select.set_scalar_arg_dtypes(
                [None, None, np.int32, None, np.int32, None, None, np.int32, None, np.float64, None, None]
            )
            self.is_cpu = device_type_name(dev) == "cpu"
        self._buffers: dict[str, tuple[int, object]] = {}
        self._subs: dict[tuple, tuple] = {}  # sub-buffers, each with the buffer it views (kept alive)
        self._up: tuple[np.ndarray, object] | None = None  # the ransac staging array and its buffer
        # CPU devices that compute in host memory read a USE_HOST_PTR buffer where it lies: a job's
        # points and sets are then written straight into device-visible memory, no upload command
        # (-0.17 ms a job on PoCL, docs/accelerators.md); checked once by behaviour (_host_ptr_is_read)
        self.zero_copy = (
            self.with_ransac and device_type_name(dev) == "cpu" and bool(dev.host_unified_memory) and self._host_ptr_is_read()
        )  # fmt: skip
        self._args: dict[int, tuple] = {}  # per kernel, the arguments last set (kept alive: see _set_args)
        self._locals: dict[int, object] = {}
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

    def _staging(self, nbytes: int) -> tuple[np.ndarray, object]:
        """(the reusable host array a ransac job's input is assembled in, the device buffer it goes
        to). With zero_copy the buffer is the array itself (USE_HOST_PTR, page-aligned so that the
        driver does not fall back to a copy), else a device buffer the job uploads to. Each job ends
        waiting for its read, or for the whole queue when it fails, so no command that reads the
        array is pending when the next job writes it."""
        if self._up is None or self._up[0].nbytes < nbytes:
            size = max(nbytes, 64 * 1024)
            if self.zero_copy:
                arr = _page_aligned(size)
                buf = cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.USE_HOST_PTR, hostbuf=arr)
            else:
                arr, buf = np.empty(size, dtype=np.uint8), cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY, size)
            self._up = (arr, buf)
        return self._up[0][:nbytes], self._up[1]

    def _host_ptr_is_read(self) -> bool:
        """Whether kernels see host writes to a USE_HOST_PTR buffer made before them without a map
        (true where the device computes in that very memory, as PoCL's CPU devices do; the OpenCL
        spec lets a driver keep a copy instead). Two writes, each copied on the device and read back."""
        arr = _page_aligned(4096)
        src = cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.USE_HOST_PTR, hostbuf=arr)
        dst = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, arr.nbytes)
        back = np.empty_like(arr)
        for value in (0x5A, 0xA5):
            arr[:] = value
            cl.enqueue_copy(self.queue, dst, src)
            cl.enqueue_copy(self.queue, back, dst, is_blocking=True)
            if not np.all(back == value):
                return False
        return True

    def _sub_buffer(self, buf, origin: int, size: int):
        """size bytes of buf from byte origin (a multiple of the base address alignment), cached."""
        key = (id(buf), origin, size)
        sub = self._subs.get(key)
        if sub is None:
            if len(self._subs) > 64:
                self._subs.clear()
            sub = self._subs[key] = (buf, buf.get_sub_region(origin, size))
        return sub[1]

    def _set_args(self, kernel, *args) -> None:
        """kernel.set_args(*args) unless they are the ones it holds: OpenCL kernels keep their
        arguments between launches, and a job like the last one (same buffers, sizes, sigma)
        re-set them for nothing (a __local argument ~6 us in PoCL). The tuple keeps the buffers
        it names alive, so a buffer comparing equal is the very one still set, not a successor
        that reuses a freed handle. Called under the runner's lock only."""
        key = id(kernel)  # the runner's kernels live as long as it does (function_name costs a query)
        if self._args.get(key) != args:
            kernel.set_args(*args)
            self._args[key] = args

    def _local(self, nbytes: int):
        """One cl.LocalMemory per size, so _set_args sees the same argument again."""
        lm = self._locals.get(nbytes)
        if lm is None:
            if len(self._locals) > 64:
                self._locals.clear()
            lm = self._locals[nbytes] = cl.LocalMemory(nbytes)
        return lm

    def _local_bytes(self, n: int, itemsize: int) -> int:
        need = (n + NORMALIZE_WG) * itemsize
        if need > int(self.device.local_mem_size):
            raise AccelJobError(
                f"{self.caps.name}: {n} points need {need} bytes of local memory, the device has {self.device.local_mem_size}"
            )
        return need

    @staticmethod
    def _kernel_ms(event) -> float:
        """A command's device time from its profiling info (read directly: ~0.15 us, where
        event.profile.end took ~2.4 us)."""
        return (event.get_profiling_info(_END) - event.get_profiling_info(_START)) * 1e-6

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
            self._set_args(self.k_norm, b_in, n1, n2, b_out, b_par, self._local(max(n1, n2, 1) * 8), self._local(NORMALIZE_WG * 8))
            ev = cl.enqueue_nd_range_kernel(q, self.k_norm, (frames * NORMALIZE_WG,), (NORMALIZE_WG,))
            out = np.empty_like(pts)
            par = np.empty(8, dtype=np.float32)
            cl.enqueue_copy(q, out, b_out, is_blocking=False)
            cl.enqueue_copy(q, par, b_par, is_blocking=True)
            kms = self._kernel_ms(ev)
        par = par.astype(np.float64)

        def tmat(p):
            return np.array([[p[2], 0.0, -p[0] * p[2]], [0.0, p[3], -p[1] * p[3]], [0.0, 0.0, 1.0]])

        out = out.astype(np.float64)
        return NormalizeResult(
            points1n=out[:n1], points2n=None if p2 is None else out[n1:], T1=tmat(par[:4]),
            T2=None if p2 is None else tmat(par[4:]), backend=self.caps.backend, kernel_ms=kms,
        )  # fmt: skip

    def ransac(self, job: RansacJob):
        """One ransac_hf job. Only the checks a kernel needs to stay in bounds run before the first
        command (validate_ransac_inputs); the scene checks (check_ransac_scene: distinct matches,
        deviation, collinearity) run on the host while the kernels do. A scene that fails them
        raises the same AccelJobError as validate_ransac, once the queue has drained: the kernels
        are safe on such scenes (every loop has a fixed bound, zero deviation only makes NaNs,
        which score as outliers, select_best clamps a best index of -1), their output is dropped."""
        if not self.with_ransac:
            raise AccelJobError(f"{self.caps.name}: ransac_hf needs double precision (cl_khr_fp64), which this device lacks")
        inputs = validate_ransac_inputs(job)
        n, it = inputs.x1.shape[0], inputs.iterations
        self._local_bytes(n, 16)
        n_out = 4 * it + 29  # doubles (scores, counts, best iterations and models), then 2 n mask bytes
        result = np.empty(8 * n_out + 2 * n, dtype=np.uint8)
        with self.lock:
            try:
                sets, evs, read = self._enqueue_ransac(inputs, result)
                check_ransac_scene(inputs.x1, inputs.x2)  # on the host while the kernels run
                read.wait()
            except BaseException:
                self.queue.finish()  # nothing of this job may still use the staging array or the buffers
                raise
            per_kernel = [self._kernel_ms(e) for e in evs]
            kms = sum(per_kernel)
            self.last_kernel_ms = dict(zip(RANSAC_KERNELS, per_kernel))
        out = result[: 8 * n_out].view(np.float64)
        return result_from_device(inputs.x1, sets, out, result[8 * n_out :], self.caps.backend, kms)

    def _enqueue_ransac(self, inputs: RansacInputs, result: np.ndarray):
        """Queue a job's upload, its four kernels and the read into result (nothing waits);
        -> (sample sets, kernel events, read event). Under the lock."""
        x1, sigma, it = inputs.x1, inputs.sigma, inputs.iterations
        n = x1.shape[0]
        q = self.queue
        # one input array (one upload, or none with zero_copy): both frames' points (float64, (x, y)
        # interleaved) then, at the device's base address alignment, the canonical sets (int32);
        # the sets reach the kernel as a sub-buffer.
        # The sets are drawn before the first command: hypotheses needs them, and queueing the
        # points and normalize before the draw left the device idle longer than normalize takes
        # (the draw ran slower beside PoCL's waking workers; measured in docs/accelerators.md)
        sets_at = -(-32 * n // self.align) * self.align
        up, b_in = self._staging(sets_at + 32 * it)  # shared by the runner's jobs: written under the lock
        pts = up[: 32 * n].view(np.float64).reshape(2 * n, 2)
        pts[:n] = x1
        pts[n:] = inputs.x2
        sets = ransac_sets(inputs)
        up[sets_at : sets_at + 32 * it].view(np.int32).reshape(it, 8)[:] = canonical_sets(sets)
        nchunks = -(-n // self.score_chunk)
        hyp_per_item = -(-it // SCORE_ITEMS_PER_CHUNK)
        nblocks = -(-it // hyp_per_item)
        sreal = 4 if self.score_real == "float" else 8
        b_pts = self._sub_buffer(b_in, 0, 32 * n)  # only the points: a __constant argument where it fits
        b_sets = self._sub_buffer(b_in, sets_at, 32 * it)
        b_pn = self._buffer("r_pn", 32 * n)
        b_par = self._buffer("r_par", 8 * 8)
        b_md = self._buffer("r_models_d", it * 27 * 8)
        b_ms = self._buffer("r_models_s", it * 27 * sreal)
        b_valid = self._buffer("r_valid", it * 2 * 4)
        b_psc = self._buffer("r_psc", it * nchunks * 2 * 4)
        b_pcnt = self._buffer("r_pcnt", it * nchunks * 2 * 4)
        b_out = self._buffer("r_out", result.nbytes)
        inv_sigma = 1.0 / sigma
        if not self.zero_copy:
            cl.enqueue_copy(q, b_in, up, is_blocking=False)
        self._set_args(self.k_norm_d, b_pts, n, n, b_pn, b_par, self._local(n * 16), self._local(NORMALIZE_WG * 16))
        evs = [cl.enqueue_nd_range_kernel(q, self.k_norm_d, (2 * NORMALIZE_WG,), (NORMALIZE_WG,))]
        self._set_args(self.k_hyp, b_pn, n, b_par, b_sets, it, sigma, b_md, b_ms, b_valid)
        if self.hyp_lanes == 1:  # one work-item per iteration and model
            evs.append(cl.enqueue_nd_range_kernel(q, self.k_hyp, (2 * -(-it // HYP_WG) * HYP_WG,), (HYP_WG,)))
        else:  # one work-item per hyp_lanes iterations, both models
            evs.append(cl.enqueue_nd_range_kernel(q, self.k_hyp, (-(-it // self.hyp_lanes),), (1,)))
        self._set_args(self.k_score, b_pts, n, b_par, inv_sigma, b_ms, it, hyp_per_item, b_psc, b_pcnt)
        local = (1, 1) if self.is_cpu else None  # CPUs: one work-item per work-group, vectors inside
        evs.append(cl.enqueue_nd_range_kernel(q, self.k_score, (nchunks, nblocks), local))
        self._set_args(self.k_select, b_psc, b_pcnt, nchunks, b_valid, it, b_md, b_pts, n, b_par, inv_sigma, b_ms, b_out)
        evs.append(cl.enqueue_nd_range_kernel(q, self.k_select, (SELECT_WG,), (SELECT_WG,)))
        read = cl.enqueue_copy(q, result, b_out, is_blocking=False)
        return sets, evs, read


def _page_aligned(nbytes: int, page: int = 4096) -> np.ndarray:
    """nbytes of uint8 starting at a page boundary (a view into a slightly larger array)."""
    raw = np.empty(nbytes + page, dtype=np.uint8)
    start = -raw.ctypes.data % page
    return raw[start : start + nbytes]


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
    if isinstance(job, OrbJob):
        validate_orb(job)  # a bad job gets the same error as on every backend
        raise AccelJobError(f"{runner.caps.name}: orb_extract is not served by this device (its capabilities do not list it)")
    raise AccelJobError(f"not an accel job: {type(job).__name__}")
