"""orb_extract on an NVIDIA GPU through CuPy: kernels/orb.cu with the math of kernels/orb_math.cl
that the OpenCL kernels use, the same layout (opencl_orb.orb_layout) and the same host share
(pyramid with cv2.resize, the reference's quadtree, result assembly).

NOT RUN: this machine has no NVIDIA GPU and no CuPy, so this path has never been compiled or
run; the tests that would run it skip with the cuda backend's reason (docs/accelerators.md).
"""

from __future__ import annotations

import numpy as np

from hetslam.accel.jobs import OrbInputs, OrbResult
from hetslam.accel.opencl_orb import (
    CELL_WG, REGION_OFF, _distribute, _empty, _fill_pyramid, assemble_result, orb_cuda_source, orb_layout,
    pattern_vectors,
)  # fmt: skip
from hetslam.accel.orb_pattern import orb_pattern

BLOCK = 128
CUDA_ORB_KERNELS = ("fast_scores", "fast_strong", "fast_weak", "orb_blur", "orb_describe")


class CudaOrb:
    """One GPU's orb_extract modules (one per threshold pair) and constant tables; used under the
    CudaRunner's lock and device/stream context."""

    def __init__(self, cp):
        from hetslam.features.orientation import circle_umax

        self.cp = cp
        self._modules: dict[tuple[int, int], dict] = {}
        self.pattern = cp.asarray(pattern_vectors(orb_pattern()))
        self.umax = cp.asarray(circle_umax().astype(np.int32))
        self.key_guess = 4096

    def _kernels(self, ini: int, mn: int) -> dict:
        k = self._modules.get((ini, mn))
        if k is None:
            mod = self.cp.RawModule(code=orb_cuda_source(ini, mn), options=("-std=c++14",))
            k = self._modules[(ini, mn)] = {name: mod.get_function(name) for name in CUDA_ORB_KERNELS}
        return k

    def run(self, inputs: OrbInputs, backend: str) -> OrbResult:
        cp = self.cp
        img = inputs.image
        h, w = img.shape
        lay = orb_layout(w, h, inputs.n_features, inputs.scale_factor, inputs.n_levels)
        k = self._kernels(inputs.ini_th_fast, inputs.min_th_fast)
        n_levels = np.int32(len(lay.sizes))
        host = np.zeros(lay.img_bytes, np.uint8)
        _fill_pyramid(host, lay, img)
        d_img = cp.asarray(host)
        d_lv = cp.asarray(np.ascontiguousarray(lay.table))
        d_map = cp.empty(lay.map_bytes, cp.uint8)
        d_blur = cp.empty(lay.img_bytes, cp.uint8)
        cap = max(lay.map_bytes // 4, 1024)
        d_keys = cp.empty(cap + 1, cp.uint64)
        d_flags = cp.empty(lay.n_cells, cp.int32)
        start, end = cp.cuda.Event(), cp.cuda.Event()
        start.record()
        n_items = max(lay.n_score_items, lay.n_cells)
        k["fast_scores"](((n_items + BLOCK - 1) // BLOCK,), (BLOCK,),
                         (d_img, d_lv, n_levels, np.int32(lay.n_score_items), d_map, d_flags, np.int32(lay.n_cells), d_keys))
        k["fast_strong"](((lay.n_score_items + BLOCK - 1) // BLOCK,), (BLOCK,),
                         (d_map, d_lv, n_levels, np.int32(lay.n_score_items), d_keys, np.int32(cap), d_flags))
        k["fast_weak"]((lay.n_cells,), (CELL_WG,), (d_img, d_map, d_lv, n_levels, d_keys, np.int32(cap), d_flags))
        k["orb_blur"](((lay.n_blur_items + BLOCK - 1) // BLOCK,), (BLOCK,),
                      (d_img, d_lv, n_levels, np.int32(lay.n_blur_items), d_blur))  # fmt: skip
        mid = cp.cuda.Event()
        mid.record()
        head = cp.asnumpy(d_keys[: min(self.key_guess, cap) + 1])
        count = int(head[:1].view(np.int32)[0])
        if count > cap:
            from hetslam.accel.errors import AccelJobError

            raise AccelJobError(f"cuda: orb_extract found {count} corners, more than its buffer of {cap}")
        keys = head[1 : count + 1] if count < len(head) else cp.asnumpy(d_keys[1 : count + 1])
        self.key_guess = max(self.key_guess, int(count * 1.25) + 64)
        kp_level, kp_x, kp_y, kp_resp = _distribute(np.sort(keys), lay)
        n = len(kp_level)
        if n == 0:
            return _empty(backend)
        kp = np.stack([kp_level, kp_x + REGION_OFF, kp_y + REGION_OFF], axis=1).astype(np.int32)
        d_kp = cp.asarray(kp)
        d_out = cp.empty((n, 10), cp.int32)
        start2 = cp.cuda.Event()
        start2.record()
        k["orb_describe"](((n + BLOCK - 1) // BLOCK,), (BLOCK,),
                          (d_img, d_blur, d_lv, d_kp, np.int32(n), self.pattern, self.umax, d_out))  # fmt: skip
        end.record()
        out = cp.asnumpy(d_out)
        end.synchronize()
        kms = float(cp.cuda.get_elapsed_time(start, mid) + cp.cuda.get_elapsed_time(start2, end))
        return assemble_result(out, kp, kp_resp, lay, (h, w), backend, kms)
