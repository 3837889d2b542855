"""What the orb_extract kernels need to know of cv2.ORB's descriptor, read off the cv2 in use.

The reference's descriptors come from cv2.ORB.compute (features/descriptors.py). Its 256 point
pairs (the learned rBRIEF pattern) are recovered here by probing compute() itself, so the kernels
sample exactly the pairs this cv2 samples and no table is copied into the repository:

1. images that vary along x only (then y only), random per column, at angle 0: bit j is
   blurred(a_j) < blurred(b_j), with the blur known exactly (cv2.sepFilter2D with
   cv2.getGaussianKernel(7, 2), the filter ORB smooths with; checked bitwise by the tests), which
   leaves per pair the (a_x, b_x) and (a_y, b_y) consistent with every probe;
2. random 2-D images to separate what one axis alone cannot (a_x == b_x, say).
Then `check_model` compares a numpy model of the whole descriptor (pattern, blur, rotation and
rounding as the kernels do it) with cv2.ORB.compute on a random image at random angles; a
mismatch is an AccelJobError at set-up rather than wrong descriptors later.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from hetslam.accel.errors import AccelJobError

PAIRS = 256
REACH = 18  # |pattern coordinate| <= 13, so 18 covers the search with margin
_C = 40  # probe images are (2 C + 1)^2 with the keypoint at their centre
_N = 2 * _C + 1


def _engine() -> cv2.ORB:
    from hetslam.features.descriptors import make_descriptor_engine

    return make_descriptor_engine()


def blur_kernel() -> np.ndarray:
    """(7,) float32: cv2.getGaussianKernel(7, 2), the taps cv2.ORB's smoothing multiplies with."""
    return cv2.getGaussianKernel(7, 2).ravel().astype(np.float32)


def cv2_blur(img: np.ndarray) -> np.ndarray:
    k = cv2.getGaussianKernel(7, 2)
    return cv2.sepFilter2D(img, -1, k, k, borderType=cv2.BORDER_REFLECT_101)


def _bits(engine, img: np.ndarray, angle: float = 0.0) -> np.ndarray:
    kps, desc = engine.compute(img, [cv2.KeyPoint(float(_C), float(_C), 31.0, angle)])
    if desc is None or len(kps) != 1:
        raise AccelJobError("orb pattern probe: cv2.ORB.compute dropped the probe keypoint")
    return np.unpackbits(desc[0], bitorder="little").astype(bool)  # bit k of byte i: pair 8 i + k


@lru_cache(maxsize=1)
def orb_pattern() -> np.ndarray:
    """(256, 4) int8: pair j compares point (a_x, a_y) with (b_x, b_y) at angle 0."""
    engine = _engine()
    rng = np.random.default_rng(20261221)
    offs = np.arange(-REACH, REACH + 1)
    n = len(offs)

    def one_axis(axis: int, probes: int = 48) -> np.ndarray:
        cand = np.ones((PAIRS, n, n), bool)  # per pair: which (a, b) coordinates agree so far
        for _ in range(probes):
            r = rng.integers(0, 256, _N, dtype=np.uint8)
            img = np.ascontiguousarray(np.tile(r, (_N, 1)) if axis == 0 else np.tile(r[:, None], (1, _N)))
            blurred = cv2_blur(img).astype(np.int32)
            prof = blurred[_C, _C + offs] if axis == 0 else blurred[_C + offs, _C]
            cand &= (prof[:, None] < prof[None, :])[None] == _bits(engine, img)[:, None, None]
        return cand

    cx, cy = one_axis(0), one_axis(1)
    joint = []
    for j in range(PAIRS):
        xs, ys = np.argwhere(cx[j]), np.argwhere(cy[j])
        joint.append(np.array([[ax, ay, bx, by] for ax, bx in xs for ay, by in ys], dtype=np.int64).reshape(-1, 4))
    for _ in range(400):
        if all(len(c) == 1 for c in joint):
            break
        img = rng.integers(0, 256, (_N, _N), dtype=np.uint8)
        blurred = cv2_blur(img).astype(np.int32)
        bits = _bits(engine, img)
        for j, c in enumerate(joint):
            if len(c) > 1:
                pred = blurred[_C + offs[c[:, 1]], _C + offs[c[:, 0]]] < blurred[_C + offs[c[:, 3]], _C + offs[c[:, 2]]]
                joint[j] = c[pred == bits[j]]
    bad = [j for j, c in enumerate(joint) if len(c) != 1]
    if bad:
        raise AccelJobError(f"orb pattern probe: pairs {bad[:8]} of cv2.ORB's pattern could not be pinned down")
    pattern = np.array([offs[c[0]] for c in joint], dtype=np.int8)
    check_model(pattern, engine)
    pattern.setflags(write=False)
    return pattern


def describe_model(blurred: np.ndarray, x: np.ndarray, y: np.ndarray, angle_deg: np.ndarray,
                   pattern: np.ndarray) -> np.ndarray:  # fmt: skip
    """(N,32) uint8 rBRIEF of integer points (x, y) of a blurred level, the way orb_describe
    computes it (float32 rotation, round half to even)."""
    f32 = np.float32
    ang = (np.asarray(angle_deg).astype(f32) * f32(np.pi / 180.0)).astype(f32)
    a = np.cos(ang.astype(np.float64)).astype(f32)[:, None]
    b = np.sin(ang.astype(np.float64)).astype(f32)[:, None]
    p = pattern.astype(f32)

    def sample(px, py):
        ix = np.rint((px * a).astype(f32) - (py * b).astype(f32)).astype(np.int64)
        iy = np.rint((px * b).astype(f32) + (py * a).astype(f32)).astype(np.int64)
        return blurred[y[:, None] + iy, x[:, None] + ix]

    bits = sample(p[:, 0], p[:, 1]) < sample(p[:, 2], p[:, 3])
    return np.packbits(bits, axis=1, bitorder="little")


def check_model(pattern: np.ndarray, engine=None, n: int = 400, seed: int = 7) -> None:
    """describe_model == cv2.ORB.compute on a random image at random angles, or AccelJobError."""
    engine = engine or _engine()
    rng = np.random.default_rng(seed)
    img = cv2_blur(rng.integers(0, 256, (160, 240), dtype=np.uint8))  # smooth content, like a level
    x = rng.integers(20, 220, n)
    y = rng.integers(20, 140, n)
    deg = rng.uniform(0.0, 360.0, n)
    kps = cv2.KeyPoint_convert(np.stack([x, y], 1).astype(np.float32), 31.0)
    for kp, a in zip(kps, deg.tolist()):
        kp.angle = a
    out_kps, ref = engine.compute(img, kps)
    if ref is None or len(out_kps) != n:
        raise AccelJobError("orb pattern check: cv2.ORB.compute dropped keypoints of the check image")
    got = describe_model(cv2_blur(img), x, y, deg, pattern)
    bad = int((got != ref).any(axis=1).sum())
    if bad:
        raise AccelJobError(f"orb pattern check: {bad} of {n} descriptors differ from this cv2's ORB; the kernels' model of it does not hold")
