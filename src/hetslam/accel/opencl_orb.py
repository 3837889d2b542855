"""orb_extract on an OpenCL device: kernels/orb.cl plus the host's share (pyramid, quadtree).

Per job: the host copies the image into the packed level buffer as level 0 and queues level 0's
fast_scores, fast_strong and fast_weak, builds the other levels with cv2.resize straight into the
buffer (the reference's resize, bit for bit; on a CPU device the buffer is the device's memory, no
upload) and queues the same kernels for them (one launch each for all of them), then the read of
the corners and orb_blur, which runs while the host distributes the corners with the reference's
quadtree (features/quadtree.py, all levels in one pass); then orb_describe for the kept keypoints
and one read.
On CPU devices in host memory the smoothing is cv2's filter on the host, while the FAST kernels
run, instead of orb_blur (faster in the A/B, docs/accelerators.md). On PoCL CPU devices the
quadtree is the orb_quadtree kernel (kernels/orb_quadtree.cl) queued between the FAST kernels and
orb_describe, so the host waits once, reads two small buffers and never reads the corners. Keypoint
order, angles (from the device's integer moments, with the reference's float64 formula), level-0
positions and sizes are computed on the host exactly as features/orb_extractor.py does.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from hetslam.accel.errors import AccelJobError
from hetslam.accel.jobs import OrbInputs, OrbResult
from hetslam.accel.kernel_sources import kernel_text
from hetslam.accel.orb_pattern import blur_kernel, orb_pattern

CELL_WG = 32  # work-items per cell work-group in fast_weak (a cell is at most 59 px wide)
BLUR_ROWS = 16  # rows per orb_blur work-item (6 extra row filters per BLUR_ROWS rows)
FAST_BORDER = 3
EDGE_THRESHOLD = 19
CELL_SIZE = 30
REGION_OFF = EDGE_THRESHOLD - FAST_BORDER
PATCH_SIZE = 31
SLACK = 64  # bytes after the last level: fast_scores' last vector may read 2 bytes past a row
ORB_KERNELS = ("fast_scores", "fast_strong", "fast_weak", "orb_blur", "orb_describe")
QT_STRIDE = 7  # ints per level in orb_quadtree's level table (kernels/orb_quadtree.cl)
LV_FIELDS = ("IMG_OFF", "W", "H", "REG_W", "REG_H", "MAP_OFF", "MAP_STRIDE", "NCOLS", "NROWS", "WCELL", "HCELL",
             "CELL_BASE", "ITEM_BASE", "BLUR_BASE", "WIDE_BASE")  # fmt: skip
WIDE = 64  # pixels per fast_scores work-item on PoCL CPU devices (clang vectors of 64 bytes)
STRONG_CHUNKS = 32  # 16-pixel chunks per fast_strong work-item (8: 1.24 ms median, 32: 1.00 in one A/B each)


def _float_literal(v: np.float32) -> str:
    """The shortest decimal that reads back as this float32 (OpenCL C rounds 'f' literals correctly)."""
    return f"{np.format_float_scientific(np.float32(v), unique=True)}f"


def orb_defines(ini_th: int, min_th: int) -> dict:
    """The compile-time constants both orb.cl and orb.cu take (thresholds, layout, blur taps)."""
    k = blur_kernel()
    d = {"MIN_TH": min_th, "INI_TH": ini_th, "CELL_WG": CELL_WG, "STRONG_CHUNKS": STRONG_CHUNKS, "BLUR_ROWS": BLUR_ROWS, "LV_STRIDE": len(LV_FIELDS),
         "BK0": _float_literal(k[0]), "BK1": _float_literal(k[1]), "BK2": _float_literal(k[2]),
         "BK3": _float_literal(k[3])}  # fmt: skip
    d.update({f"LV_{f}": i for i, f in enumerate(LV_FIELDS)})
    return d


def _defines(d: dict) -> str:
    return "".join(f"#define {a} {b}\n" for a, b in d.items())


def orb_program_source(ini_th: int, min_th: int, fp64: bool, texts: dict[str, str] | None = None, wide: bool = False,
                       gather: bool = False, cell_wg: int = CELL_WG) -> str:  # fmt: skip
    """One OpenCL program: defines, orb_math.cl (the math orb.cu shares), orb.cl; `texts` may give
    other versions of those files (benchmarks/ab_orb_kernels.py builds a git revision's)."""
    texts = texts or {}
    d = orb_defines(ini_th, min_th)
    d.update({"ORB_FN": "inline", "ORB_GLOBAL": "__global", "ORB_CONST": "__constant", "ORB_RINT(x)": "convert_int_rte(x)",
              "ORB_MUL(a, b)": "((a) * (b))", "ORB_ADD(a, b)": "((a) + (b))", "ORB_SUB(a, b)": "((a) - (b))",
              "ORB_FMA(a, b, c)": "fma(a, b, c)", "ORB_U64": "ulong"})  # fmt: skip
    head = "#pragma OPENCL FP_CONTRACT OFF\n"
    if wide:
        d["WIDE_SCORES"] = WIDE
    if gather:
        d["ORB_GATHER512"] = 1
    d["CELL_WG"] = cell_wg
    d["QT_STRIDE"] = QT_STRIDE
    if fp64:
        d["HAVE_FP64"] = 1
        head += "#pragma OPENCL EXTENSION cl_khr_fp64 : enable\n"
    # orb_quadtree.cl: a revision's texts (benchmarks) may predate it
    quadtree = texts.get("orb_quadtree.cl", "" if texts else kernel_text("orb_quadtree.cl"))
    return (_defines(d) + head + texts.get("orb_math.cl", kernel_text("orb_math.cl")) + "\n" + texts.get("orb.cl", kernel_text("orb.cl"))
            + "\n" + quadtree)  # fmt: skip


def orb_cuda_source(ini_th: int, min_th: int) -> str:
    """The CUDA module (NVRTC via CuPy): defines, orb_math.cl, orb.cu."""
    d = orb_defines(ini_th, min_th)
    d.update({"ORB_FN": "__device__ inline", "ORB_GLOBAL": "", "ORB_CONST": "__constant__",
              "ORB_RINT(x)": "__float2int_rn(x)", "ORB_MUL(a, b)": "__fmul_rn(a, b)", "ORB_ADD(a, b)": "__fadd_rn(a, b)",
              "ORB_SUB(a, b)": "__fsub_rn(a, b)", "ORB_FMA(a, b, c)": "__fmaf_rn(a, b, c)", "HAVE_FP64": 1,
              "ORB_U64": "unsigned long long"})  # fmt: skip
    head = "typedef unsigned char uchar;\n#ifndef M_PI\n#define M_PI 3.14159265358979323846\n#endif\n"  # NVRTC has no M_PI
    return (_defines(d) + head + kernel_text("orb_math.cl")
            + "\n" + kernel_text("orb.cu"))  # fmt: skip


@dataclass(frozen=True)
class OrbLayout:
    """Where every level lies in the packed buffers, for one image size and settings."""

    sizes: tuple[tuple[int, int], ...]  # (width, height) per level
    table: np.ndarray  # (levels, len(LV_FIELDS)) int32
    img_bytes: int
    map_bytes: int
    n_cells: int
    n_score_items: int  # 16-pixel chunks of the score map (fast_strong; fast_scores elsewhere)
    n_wide_items: int  # WIDE-pixel chunks (fast_scores on PoCL CPU devices)
    n_blur_items: int
    budgets: np.ndarray  # features per level
    scale_factors: np.ndarray


@lru_cache(maxsize=16)
def orb_layout(width: int, height: int, n_features: int, scale_factor: float, n_levels: int) -> OrbLayout:
    from hetslam.features.pyramid import features_per_level, level_scales, level_sizes

    scales, _, _ = level_scales(scale_factor, n_levels)
    sizes = level_sizes(width, height, scales)
    rows = []
    img_off = map_off = cells = items = blur = wide = 0
    for w, h in sizes:
        rw, rh = w - 2 * REGION_OFF, h - 2 * REGION_OFF
        stride = -(-rw // WIDE) * WIDE  # a multiple of both chunk widths
        ncols, nrows = max(rw // CELL_SIZE, 1), max(rh // CELL_SIZE, 1)
        wc, hc = -(-rw // ncols), -(-rh // nrows)
        rows.append([img_off, w, h, rw, rh, map_off, stride, ncols, nrows, wc, hc, cells, items, blur, wide])
        img_off += -(-(w * h) // 64) * 64  # each level 64-byte aligned
        map_off += stride * rh
        cells += ncols * nrows
        items += rh * (stride // 16)
        wide += rh * (stride // WIDE)
        blur += -(-h // BLUR_ROWS) * -(-w // 16)
    table = np.array(rows, dtype=np.int32)
    table.setflags(write=False)
    budgets = features_per_level(n_features, scale_factor, n_levels)
    return OrbLayout(tuple(sizes), table, img_off + SLACK, map_off + SLACK, cells, items, wide, blur, budgets, scales)


@dataclass(frozen=True)
class QuadtreeTables:
    """orb_quadtree's inputs for one layout: its level table (QT_STRIDE ints per level), the path
    tables of every level end to end (features/quadtree._level_tables) and the output slots."""

    qlv: np.ndarray  # (levels, QT_STRIDE) int32: x table offset, y table offset, depth, budget, first slot, slots, code bits
    xpart: np.ndarray  # uint32
    ypart: np.ndarray  # uint32
    n_slots: int


def quadtree_tables(lay: OrbLayout) -> QuadtreeTables | None:
    """The device quadtree's tables, or None where a level's path codes do not fit the kernel's
    sort key (30 bits above the corner's 34; only images far above KITTI's size)."""
    from hetslam.features.quadtree import _level_tables

    sizes = tuple((int(r[3]), int(r[4])) for r in lay.table)
    x_all, x_off, y_all, y_off, depths, _ = _level_tables(sizes)
    if max(int(x_all.max()) + int(y_all.max()), 1).bit_length() > 30:
        return None
    rows, slot = [], 0
    for l, (w, h) in enumerate(sizes):
        n_ini = max(int(np.floor(w / h + 0.5)), 1)
        # kept per level: at most budget + 2 after a last round, or 4 n_ini after the first split
        # (features/quadtree._final_depths); a level that overflows makes the host redo the job
        slots = int(lay.budgets[l]) + 3 + 4 * n_ini
        code_bits = (int(x_all[x_off[l] : x_off[l + 1]].max()) + int(y_all[y_off[l] : y_off[l + 1]].max())).bit_length()
        rows.append([int(x_off[l]), int(y_off[l]), int(depths[l]), int(lay.budgets[l]), slot, slots, max(code_bits, 1)])
        slot += slots
    qlv = np.array(rows, np.int32)
    return QuadtreeTables(qlv, x_all.astype(np.uint32), y_all.astype(np.uint32), slot)


def moment_weights() -> np.ndarray:
    """(16, 32) int16 for orb_describe: row |v| of the radius-15 circle as weights u = -15..16 where
    |u| <= umax[|v|] (features/orientation.circle_umax), 0x7fff outside (a pixel not summed)."""
    from hetslam.features.orientation import circle_umax

    umax = circle_umax()
    u = np.arange(-15, 17)
    w = np.where(np.abs(u)[None, :] <= umax[:, None], u[None, :], 0x7FFF).astype(np.int16)
    return np.ascontiguousarray(w)


def pattern_vectors(pattern: np.ndarray) -> np.ndarray:
    """(16 groups, 4 coordinates, 16 pairs) float32: the pattern laid out for 16-lane loads."""
    p = pattern.astype(np.float32).reshape(16, 16, 4)
    return np.ascontiguousarray(p.transpose(0, 2, 1))


class OrbPipeline:
    """One device's orb_extract program and buffers (made by DeviceRunner at the first orb job,
    used under its lock)."""

    def __init__(self, cl, ctx, queue, device, zero_copy: bool, fp64: bool, name: str, host_blur: bool | None = None,
                 texts: dict[str, str] | None = None, wide: bool | None = None,
                 batch_quadtree: bool | None = None, early_level0: bool | None = None,
                 device_quadtree: bool | None = None, flush: bool | None = None, gather: bool | None = None,
                 cell_wg: int | None = None):  # fmt: skip
        self.cl, self.ctx, self.queue, self.name = cl, ctx, queue, name
        self.zero_copy, self.fp64 = zero_copy, fp64
        # the smoothing for the descriptors: where the device computes in host memory (a CPU),
        # cv2's filter on the host while the FAST kernels run (no transfer; job medians 38.8-53.8
        # against 48.9-69.9 ms with orb_blur in three A/B runs, docs/accelerators.md), else orb_blur
        self.host_blur = zero_copy if host_blur is None else bool(host_blur)
        self.last_host_ms: dict[str, float] = {}
        self.texts = texts
        # PoCL on a CPU: fast_scores in clang vectors of 64 bytes, one work-item per work-group
        # (AVX-512 registers; 3-8x faster than uchar16 here; PoCL's work-item vectorizer crashes on
        # such vectors in larger work-groups). Elsewhere the portable uchar16 kernel.
        self.wide = (device.type & cl.device_type.CPU) != 0 and "Portable Computing Language" in device.platform.name
        if wide is not None:
            self.wide = bool(wide)
        # all levels' quadtrees in one pass of array code (faster in the A/B, docs/accelerators.md);
        # False: one call per level, as before (kept for the A/B)
        self.batch_quadtree = True if batch_quadtree is None else bool(batch_quadtree)
        # level 0's FAST kernels queued before the host resizes the other levels; a revision's
        # kernels (texts, benchmarks/ab_orb_kernels.py) may predate fast_weak's cell from the global id
        self.early_level0 = (texts is None) if early_level0 is None else bool(early_level0)
        # fast_strong takes STRONG_CHUNKS chunks per work-item from a first chunk on (a revision's
        # kernels, benchmarks/ab_orb_kernels.py, may take one chunk per work-item)
        self.strong_chunks = "STRONG_CHUNKS" in (texts or {}).get("orb.cl", kernel_text("orb.cl"))
        # the quadtree as the orb_quadtree kernel between the FAST kernels and orb_describe (one
        # wait per job, no corner read) on PoCL's CPU device, where a work-item is compiled C;
        # elsewhere (GPUs: one work-item per level) and for a revision's kernels, on the host
        self.device_quadtree = (self.wide and texts is None) if device_quadtree is None else bool(device_quadtree)
        # clFlush after each batch of launches: PoCL started queued commands only at a later blocking
        # call, so without it the device idled while the host resized and smoothed (1.2-1.5 ms
        # from a batch's enqueue to its first kernel's start, in profiling timestamps)
        self.flush = True if flush is None else bool(flush)
        # orb_describe's pattern pixels by AVX-512 gathers (clang target builtins) where PoCL
        # compiles for an AVX-512 CPU (its device name is the LLVM CPU: 'pthread-skylake-avx512-...')
        self.gather = (self.wide and texts is None and "avx512" in device.name.lower()) if gather is None else bool(gather)
        # fast_weak's work-group per cell: on PoCL CPU devices one work-item per cell that walks
        # the cell's rows (a strong cell, two in three, costs one test instead of a work-group of
        # 32 work-items each testing it); elsewhere CELL_WG work-items, one per row
        self.cell_wg = (1 if self.wide and texts is None else CELL_WG) if cell_wg is None else int(cell_wg)
        self._programs: dict[tuple[int, int], dict] = {}
        mf = cl.mem_flags
        self.b_pattern = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=pattern_vectors(orb_pattern()))
        self.b_umax = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=moment_weights())
        self._bufs: dict[str, tuple[int, object, np.ndarray | None]] = {}
        self._lv: dict[tuple, object] = {}
        self.key_guess = 4096  # corners read with the first read (grows to what jobs need)
        self.last_kernel_ms: dict[str, float] = {}

    def _kernels(self, ini: int, mn: int) -> dict:
        """The program for one threshold pair (the thresholds are compile-time constants)."""
        k = self._programs.get((ini, mn))
        if k is None:
            cl = self.cl
            src = orb_program_source(ini, mn, self.fp64, self.texts, wide=self.wide, gather=self.gather, cell_wg=self.cell_wg)
            try:
                prg = cl.Program(self.ctx, src).build(options=["-cl-std=CL1.2"])
            except cl.Error as exc:
                raise AccelJobError(f"{self.name}: orb_extract program build failed: {exc}") from exc
            k = {name: cl.Kernel(prg, name) for name in ORB_KERNELS}
            if "__kernel void orb_quadtree" in src:
                k["orb_quadtree"] = cl.Kernel(prg, "orb_quadtree")
                k["orb_quadtree"].set_scalar_arg_dtypes([None, np.int32, np.int32] + [None] * 5 + [np.int32, None])
            i32 = np.int32
            k["fast_scores"].set_scalar_arg_dtypes([None, None, i32, i32, None, None, i32, None])
            if self.strong_chunks:
                k["fast_strong"].set_scalar_arg_dtypes([None, None, i32, i32, i32, None, i32, None])
            else:
                k["fast_strong"].set_scalar_arg_dtypes([None, None, i32, i32, None, i32, None])
            k["fast_weak"].set_scalar_arg_dtypes([None, None, None, i32, None, i32, None])
            k["orb_blur"].set_scalar_arg_dtypes([None, None, i32, i32, None])
            k["orb_describe"].set_scalar_arg_dtypes([None, None, None, None, i32, None, None, None])
            if len(self._programs) > 4:
                self._programs.clear()
            self._programs[(ini, mn)] = k
        return k

    def _buffer(self, key: str, nbytes: int, host: bool = False):
        """(device buffer, host array or None) of at least nbytes, grown never shrunk; host=True
        gives a host array the buffer is made on (USE_HOST_PTR) where the device computes in host
        memory, else a plain host array to copy to and from."""
        have = self._bufs.get(key)
        if have is None or have[0] < nbytes:
            cl = self.cl
            size = max(nbytes, 4096)
            arr = None
            if host:
                from hetslam.accel.opencl_runtime import _page_aligned

                arr = _page_aligned(size)
                if self.zero_copy:
                    buf = cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY | cl.mem_flags.USE_HOST_PTR, hostbuf=arr)
                else:
                    buf = cl.Buffer(self.ctx, cl.mem_flags.READ_ONLY, size)
            else:
                buf = cl.Buffer(self.ctx, cl.mem_flags.READ_WRITE, size)
            have = (size, buf, arr)
            self._bufs[key] = have
        return have[1], have[2]

    def _level_table(self, layout: OrbLayout):
        key = id(layout)
        b = self._lv.get(key)
        if b is None:
            if len(self._lv) > 16:
                self._lv.clear()
            b = self._lv[key] = (layout, self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_ONLY | self.cl.mem_flags.COPY_HOST_PTR,
                                                         hostbuf=np.ascontiguousarray(layout.table)))  # fmt: skip
        return b[1]

    def _quadtree(self, lay: OrbLayout) -> tuple[QuadtreeTables, tuple] | None:
        """quadtree_tables(lay) and its device buffers, made once per layout (None: does not fit)."""
        key = ("quadtree", id(lay))
        b = self._lv.get(key)
        if b is None:
            qt = quadtree_tables(lay)
            if len(self._lv) > 16:
                self._lv.clear()
            mf = self.cl.mem_flags
            bufs = None if qt is None else tuple(self.cl.Buffer(self.ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
                                                 for a in (qt.qlv, qt.xpart, qt.ypart))  # fmt: skip
            b = self._lv[key] = (lay, None if qt is None else (qt, bufs))
        return b[1]

    def run(self, inputs: OrbInputs, backend: str) -> OrbResult:
        return self._run(inputs, backend, self.device_quadtree)

    def _run(self, inputs: OrbInputs, backend: str, device_quadtree: bool) -> OrbResult:
        cl, q = self.cl, self.queue
        t0 = time.perf_counter()
        img = inputs.image
        h, w = img.shape
        lay = orb_layout(w, h, inputs.n_features, inputs.scale_factor, inputs.n_levels)
        kern = self._kernels(inputs.ini_th_fast, inputs.min_th_fast)
        n_levels = len(lay.sizes)
        b_lv = self._level_table(lay)
        b_img, host_img = self._buffer("img", lay.img_bytes, host=True)
        b_map, _ = self._buffer("map", lay.map_bytes)
        cap = max(lay.map_bytes // 4, 1024)  # strict local maxima: at most one pixel in four
        b_keys, _ = self._buffer("keys", 8 * (cap + 1))  # [corner count (int), pad] then the corners
        b_flags, _ = self._buffer("flags", 4 * lay.n_cells)
        n_chunks = lay.n_wide_items if self.wide else lay.n_score_items
        score_base = LV_FIELDS.index("WIDE_BASE" if self.wide else "ITEM_BASE")
        # Level 0 is the input image: its FAST kernels can run while the host resizes the other
        # levels (each level's corners depend on that level alone). The first launch of fast_scores
        # also clears the cell flags and the count, so it must cover the first n_cells work-items.
        split = self.early_level0 and n_levels > 1 and int(lay.table[1, score_base]) >= lay.n_cells
        evs: list[tuple[str, object]] = []
        levels = _fill_pyramid(host_img, lay, img, stop=1 if split else None)
        l0_bytes = int(lay.table[1, 0]) if split else lay.img_bytes
        if not self.zero_copy:
            cl.enqueue_copy(q, b_img, host_img[:l0_bytes], is_blocking=False)
        kern["fast_scores"].set_args(b_img, b_lv, n_levels, n_chunks, b_map, b_flags, lay.n_cells, b_keys)
        if self.strong_chunks:
            kern["fast_strong"].set_args(b_map, b_lv, n_levels, 0, lay.n_score_items, b_keys, cap, b_flags)
        else:
            kern["fast_strong"].set_args(b_map, b_lv, n_levels, lay.n_score_items, b_keys, cap, b_flags)
        kern["fast_weak"].set_args(b_img, b_map, b_lv, n_levels, b_keys, cap, b_flags)

        def enqueue_fast(a: int, b: int) -> None:
            """fast_scores, fast_strong, fast_weak for levels [a, b) (global offsets: the kernels
            find their level and cell from the global id)."""
            def item_range(field: int, total: int) -> tuple[int, int]:
                return int(lay.table[a, field]), (int(lay.table[b, field]) if b < n_levels else total)

            lo, hi = item_range(score_base, n_chunks)
            kern["fast_scores"].set_arg(3, np.int32(hi))
            size = _round_up((max(hi, lay.n_cells) if a == 0 else hi) - lo, 64)
            evs.append(("fast_scores", cl.enqueue_nd_range_kernel(q, kern["fast_scores"], (size,), (1,) if self.wide else None,
                                                                  global_work_offset=(lo,) if lo else None)))  # fmt: skip
            lo, hi = item_range(LV_FIELDS.index("ITEM_BASE"), lay.n_score_items)
            if self.strong_chunks:  # STRONG_CHUNKS chunks per work-item from chunk lo on
                kern["fast_strong"].set_arg(3, np.int32(lo))
                kern["fast_strong"].set_arg(4, np.int32(hi))
                size, offset = _round_up(-(-(hi - lo) // STRONG_CHUNKS), 64), None
            else:  # a revision's kernel (benchmarks/ab_orb_kernels.py): one chunk per work-item
                kern["fast_strong"].set_arg(3, np.int32(hi))
                size, offset = _round_up(hi - lo, 64), (lo,) if lo else None
            evs.append(("fast_strong", cl.enqueue_nd_range_kernel(q, kern["fast_strong"], (size,), None,
                                                                  global_work_offset=offset)))  # fmt: skip
            lo, hi = item_range(LV_FIELDS.index("CELL_BASE"), lay.n_cells)
            wg = self.cell_wg
            evs.append(("fast_weak", cl.enqueue_nd_range_kernel(q, kern["fast_weak"], ((hi - lo) * wg,), (wg,),
                                                                global_work_offset=(lo * wg,) if lo else None)))  # fmt: skip

        if split:
            enqueue_fast(0, 1)
            if self.flush:
                q.flush()
            levels = _fill_pyramid(host_img, lay, img, levels=levels)
            if not self.zero_copy:
                cl.enqueue_copy(q, b_img, host_img[l0_bytes : lay.img_bytes], dst_offset=l0_bytes, is_blocking=False)
            t_pyr = time.perf_counter()
            enqueue_fast(1, n_levels)
            if self.flush:
                q.flush()
        else:
            t_pyr = time.perf_counter()
            enqueue_fast(0, n_levels)
            if self.flush:
                q.flush()
        qt = self._quadtree(lay) if device_quadtree and "orb_quadtree" in kern else None
        if qt is not None:
            res = self._finish_on_device(kern, qt, lay, levels, b_img, b_lv, b_keys, cap, evs, (h, w), backend, t0, t_pyr)
            if res is not None:
                return res
            return self._run(inputs, backend, False)  # a level's kept keypoints overflowed its slots
        guess = min(self.key_guess, cap)
        head = np.empty(guess + 1, np.uint64)  # the count and most jobs' corners, in one read
        read = cl.enqueue_copy(q, head, b_keys, is_blocking=False)
        if self.host_blur:  # cv2's own filter on the host while the device runs the FAST kernels
            b_blur, host_blur = self._buffer("blur", lay.img_bytes, host=True)
            _fill_blurred(host_blur, lay, levels)
        else:
            b_blur, _ = self._buffer("blur", lay.img_bytes)
            kern["orb_blur"].set_args(b_img, b_lv, n_levels, lay.n_blur_items, b_blur)
            evs.append(("orb_blur", cl.enqueue_nd_range_kernel(q, kern["orb_blur"], (_round_up(lay.n_blur_items, 64),), None)))
        t_enq = time.perf_counter()
        read.wait()
        t_fast = time.perf_counter()
        count = int(head[:1].view(np.int32)[0])
        if count > cap:
            q.finish()
            raise AccelJobError(f"{self.name}: orb_extract found {count} corners, more than its buffer of {cap}")
        if count > guess:
            keys = np.empty(count + 1, np.uint64)
            cl.enqueue_copy(q, keys, b_keys, is_blocking=True)
            keys = keys[1:]
        else:
            keys = head[1 : count + 1]
        self.key_guess = max(self.key_guess, int(count * 1.25) + 64)
        kp_level, kp_x, kp_y, kp_resp = _distribute(np.sort(keys), lay, per_level=not self.batch_quadtree)
        t_qt = time.perf_counter()
        n = len(kp_level)
        if n == 0:
            q.finish()
            return _empty(backend)
        b_kp, host_kp = self._buffer("kp", 12 * n, host=True)
        kp = host_kp[: 12 * n].view(np.int32).reshape(n, 3)
        kp[:, 0] = kp_level
        kp[:, 1] = kp_x + REGION_OFF
        kp[:, 2] = kp_y + REGION_OFF
        if not self.zero_copy:
            cl.enqueue_copy(q, b_kp, kp, is_blocking=False)
        if not self.zero_copy and self.host_blur:
            cl.enqueue_copy(q, b_blur, host_blur[: lay.img_bytes], is_blocking=False)
        b_out, _ = self._buffer("out", 40 * n)  # per keypoint: 8 descriptor words, then 2 moments
        kern["orb_describe"].set_args(b_img, b_blur, b_lv, b_kp, n, self.b_pattern, self.b_umax, b_out)
        evs.append(("orb_describe", cl.enqueue_nd_range_kernel(q, kern["orb_describe"], (_round_up(n, 16),), None)))
        out = np.empty((n, 10), np.int32)
        cl.enqueue_copy(q, out, b_out, is_blocking=True)
        t_desc = time.perf_counter()
        self.last_kernel_ms = {}
        for name, e in evs:  # summed over the launches of one kernel
            ms = (e.get_profiling_info(cl.profiling_info.END) - e.get_profiling_info(cl.profiling_info.START)) * 1e-6
            self.last_kernel_ms[name] = self.last_kernel_ms.get(name, 0.0) + ms
        res = assemble_result(out, kp, kp_resp, lay, (h, w), backend, float(sum(self.last_kernel_ms.values())))
        del levels
        t_end = time.perf_counter()
        self.last_host_ms = {"pyramid": t_pyr - t0, "enqueue (+ host blur)": t_enq - t_pyr, "wait for corners": t_fast - t_enq,
                             "quadtree": t_qt - t_fast, "describe + read": t_desc - t_qt, "assemble": t_end - t_desc}  # fmt: skip
        self.last_host_ms = {k: v * 1e3 for k, v in self.last_host_ms.items()}
        return res

    def _finish_on_device(self, kern, qt_bufs, lay: OrbLayout, levels, b_img, b_lv, b_keys, cap: int, evs,
                          shape, backend: str, t0: float, t_pyr: float) -> OrbResult | None:  # fmt: skip
        """After the FAST kernels: orb_quadtree, the host smoothing, orb_describe over every output
        slot, one wait. None where the corners overflowed (raises) or a level's slots did not
        suffice (the caller redoes the job with the host quadtree)."""
        cl, q = self.cl, self.queue
        qt, (b_qlv, b_xpart, b_ypart) = qt_bufs
        n_levels, n_slots = len(lay.sizes), qt.n_slots
        b_scratch, _ = self._buffer("qt_scratch", 16 * cap + 64)
        b_marks, _ = self._buffer("qt_marks", 2 * cap + 64)
        b_qo, _ = self._buffer("qt_out", 4 * (4 * n_slots + n_levels + 1))  # slots (level, x, y), scores, kept counts, corner count
        kern["orb_quadtree"].set_args(b_keys, cap, n_levels, b_qlv, b_xpart, b_ypart, b_scratch, b_marks, n_slots, b_qo)
        evs.append(("orb_quadtree", cl.enqueue_nd_range_kernel(q, kern["orb_quadtree"], (n_levels,), (1,))))
        if self.flush:
            q.flush()
        if self.host_blur:  # cv2's own filter on the host while the device runs the FAST kernels and the quadtree
            b_blur, host_blur = self._buffer("blur", lay.img_bytes, host=True)
            _fill_blurred(host_blur, lay, levels)
            if not self.zero_copy:
                cl.enqueue_copy(q, b_blur, host_blur[: lay.img_bytes], is_blocking=False)
        else:
            b_blur, _ = self._buffer("blur", lay.img_bytes)
            kern["orb_blur"].set_args(b_img, b_lv, n_levels, lay.n_blur_items, b_blur)
            evs.append(("orb_blur", cl.enqueue_nd_range_kernel(q, kern["orb_blur"], (_round_up(lay.n_blur_items, 64),), None)))
        b_out, _ = self._buffer("out", 40 * n_slots)
        kern["orb_describe"].set_args(b_img, b_blur, b_lv, b_qo, n_slots, self.b_pattern, self.b_umax, b_out)
        evs.append(("orb_describe", cl.enqueue_nd_range_kernel(q, kern["orb_describe"], (_round_up(n_slots, 16),), None)))
        t_enq = time.perf_counter()
        qo = np.empty(4 * n_slots + n_levels + 1, np.int32)
        out = np.empty((n_slots, 10), np.int32)
        cl.enqueue_copy(q, qo, b_qo, is_blocking=False)
        cl.enqueue_copy(q, out, b_out, is_blocking=True)
        t_dev = time.perf_counter()
        kp, score = qo[: 3 * n_slots].reshape(n_slots, 3), qo[3 * n_slots : 4 * n_slots]
        status, count = qo[4 * n_slots : 4 * n_slots + n_levels], int(qo[-1])
        if count > cap:
            raise AccelJobError(f"{self.name}: orb_extract found {count} corners, more than its buffer of {cap}")
        if (status < 0).any():
            return None
        self.last_kernel_ms = {}
        for name, e in evs:  # summed over the launches of one kernel
            ms = (e.get_profiling_info(cl.profiling_info.END) - e.get_profiling_info(cl.profiling_info.START)) * 1e-6
            self.last_kernel_ms[name] = self.last_kernel_ms.get(name, 0.0) + ms
        # the used slots: the kept keypoints in the reference's order (level by level, row-major)
        used = kp[:, 0] >= 0
        kp = kp[used]
        if len(kp) == 0:
            return _empty(backend)
        res = assemble_result(out[used], kp, score[used], lay, shape, backend, float(sum(self.last_kernel_ms.values())))
        t_end = time.perf_counter()
        self.last_host_ms = {"pyramid": t_pyr - t0, "enqueue (+ host blur)": t_enq - t_pyr,
                             "wait (quadtree, describe) + read": t_dev - t_enq, "assemble": t_end - t_dev}  # fmt: skip
        self.last_host_ms = {k: v * 1e3 for k, v in self.last_host_ms.items()}
        return res


def assemble_result(out: np.ndarray, kp: np.ndarray, response: np.ndarray, lay: OrbLayout, shape: tuple[int, int],
                    backend: str, kernel_ms: float) -> OrbResult:  # fmt: skip
    """OrbResult from orb_describe's rows (8 descriptor words, m10, m01 per keypoint) and the kept
    keypoints kp (level, x, y in level pixels): angles from the integer moments and level-0
    positions and sizes exactly as features/orb_extractor.py computes them."""
    h, w = shape
    level = kp[:, 0]
    # features.pyramid.level_to_image (ratios of the rounded sizes), every level in one expression
    ratio = np.array([(w / lw, h / lh) for lw, lh in lay.sizes])[level]
    uv = (kp[:, 1:3] + 0.5) * ratio - 0.5
    octave = level.astype(np.int32)
    return OrbResult(uv=uv, octave=octave, angle=_angles(out[:, 8:]), response=response.astype(np.float64),
                     size=np.floor(PATCH_SIZE * lay.scale_factors[octave]), desc=np.ascontiguousarray(out[:, :8]).view(np.uint8),
                     backend=backend, kernel_ms=kernel_ms)  # fmt: skip


def _round_up(n: int, m: int) -> int:
    return -(-n // m) * m


def _fill_pyramid(host: np.ndarray, lay: OrbLayout, img: np.ndarray, stop: int | None = None,
                  levels: list[np.ndarray] | None = None) -> list[np.ndarray]:
    """cv2.resize each level from the one before (features/pyramid.build_pyramid), written in place
    into the packed level buffer: the levels after those already in `levels`, up to `stop`."""
    levels = [] if levels is None else levels
    for l in range(len(levels), len(lay.sizes) if stop is None else stop):
        w, h = lay.sizes[l]
        off = int(lay.table[l, 0])
        view = host[off : off + w * h].reshape(h, w)
        if l == 0:
            view[:] = img
        else:
            cv2.resize(levels[-1], (w, h), dst=view, interpolation=cv2.INTER_LINEAR)
        levels.append(view)
    return levels


def _fill_blurred(host: np.ndarray, lay: OrbLayout, levels: list[np.ndarray]) -> None:
    """Every level smoothed as cv2.ORB.compute smooths it (orb_pattern.cv2_blur), in place into
    the packed blurred-level buffer."""
    k = _GAUSS7
    for l, (w, h) in enumerate(lay.sizes):
        off = int(lay.table[l, 0])
        cv2.sepFilter2D(levels[l], -1, k, k, dst=host[off : off + w * h].reshape(h, w), borderType=cv2.BORDER_REFLECT_101)


_GAUSS7 = cv2.getGaussianKernel(7, 2)


def _distribute(keys: np.ndarray, lay: OrbLayout, per_level: bool = False):
    """Sorted corner keys (level, y, x, score packed) -> the kept keypoints of every level, in the
    reference's order (level by level, row-major), via the reference's quadtree: all levels in one
    pass of features/quadtree.distribute_quadtree_levels, or (per_level, the earlier way kept for
    benchmarks/bench_orb_extract.py --flip batch_quadtree) one distribute_quadtree call per level."""
    level = (keys >> np.uint64(34)).astype(np.int64)
    y = ((keys >> np.uint64(21)) & np.uint64(0x1FFF)).astype(np.int64)
    x = ((keys >> np.uint64(8)) & np.uint64(0x1FFF)).astype(np.int64)
    s = (keys & np.uint64(0xFF)).astype(np.float32)
    if not per_level:
        from hetslam.features.quadtree import distribute_quadtree_levels

        # the keys are sorted by (level, y, x): sorted indices are the reference's order
        keep = np.sort(distribute_quadtree_levels(level, x, y, s, [tuple(r) for r in lay.table[:, 3:5].tolist()], lay.budgets))
        return level[keep], x[keep], y[keep], s[keep]
    from hetslam.features.quadtree import distribute_quadtree

    bounds = np.searchsorted(level, np.arange(len(lay.sizes) + 1))
    out_l, out_x, out_y, out_s = [], [], [], []
    for l in range(len(lay.sizes)):
        a, b = bounds[l], bounds[l + 1]
        if a == b:
            continue
        lx, ly, ls = x[a:b], y[a:b], s[a:b]
        rw, rh = int(lay.table[l, 3]), int(lay.table[l, 4])
        keep = distribute_quadtree(lx, ly, ls, rw, rh, int(lay.budgets[l]))
        if len(keep) == 0:
            continue
        keep = np.sort(keep)  # the keys are sorted by (y, x): index order is row-major order
        out_l.append(np.full(len(keep), l, np.int64))
        out_x.append(lx[keep])
        out_y.append(ly[keep])
        out_s.append(ls[keep])
    if not out_l:
        z = np.zeros(0, np.int64)
        return z, z, z, np.zeros(0, np.float32)
    return np.concatenate(out_l), np.concatenate(out_x), np.concatenate(out_y), np.concatenate(out_s)


def _angles(moments: np.ndarray) -> np.ndarray:
    """features/orientation.ic_angles' formula on the device's exact integer moments."""
    m = moments.astype(np.float64)
    angle = np.degrees(np.arctan2(m[:, 1], m[:, 0]))
    angle = np.where(angle < 0.0, angle + 360.0, angle)
    return np.where(angle >= 360.0, 0.0, angle)


def _empty(backend: str) -> OrbResult:
    return OrbResult(uv=np.zeros((0, 2)), octave=np.zeros(0, np.int32), angle=np.zeros(0), response=np.zeros(0),
                     size=np.zeros(0), desc=np.zeros((0, 32), np.uint8), backend=backend, kernel_ms=0.0)  # fmt: skip
