"""The job contract: normalize, ransac_hf and orb_extract jobs, their results, and job validation.

Every job carries everything a stateless worker needs; every backend validates it the same way
(`validate_*` below) so a bad job gives the same clear AccelJobError wherever it is sent.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from hetslam.accel.errors import AccelJobError

MAX_NORMALIZE_POINTS = 4096  # per frame; the paper's kernel holds a frame in local memory
MAX_RANSAC_MATCHES = 8192
MAX_RANSAC_ITERATIONS = 100_000
SAMPLE_SIZE = 8  # eight-point F and DLT H both take 8 pairs (ORB-SLAM2)


@dataclass(frozen=True)
class NormalizeJob:
    """Both frames' keypoints (N1,2) and (N2,2), normalized in one job (the paper's section 4.2).

    points2 may be None for the paper's single-frame variant (Table 4); the result then has
    points2n and T2 None.
    """

    points1: np.ndarray
    points2: np.ndarray | None

    op = "normalize"


@dataclass(frozen=True)
class NormalizeResult:
    points1n: np.ndarray  # (N1,2) float64
    points2n: np.ndarray | None
    T1: np.ndarray  # (3,3) float64, eq. 5
    T2: np.ndarray | None
    backend: str = "numpy"
    kernel_ms: float | None = None  # device time from profiling events, where a backend has them

    def to_dict(self) -> dict:
        return {
            "points1n": self.points1n.tolist(),
            "points2n": None if self.points2n is None else self.points2n.tolist(),
            "T1": self.T1.tolist(),
            "T2": None if self.T2 is None else self.T2.tolist(),
            "backend": self.backend,
            "kernel_ms": self.kernel_ms,
        }


@dataclass(frozen=True)
class RansacJob:
    """Matched pairs x1 (reference frame) <-> x2 (current frame), undistorted pixels, (N,2) each.

    Give either sample_sets (iterations x 8 zero-based match indices) or seed (then the sets come
    from `sample_sets(N, iterations, seed)`); explicit sets override the seed.
    """

    x1: np.ndarray
    x2: np.ndarray
    iterations: int = 200
    sigma: float = 1.0
    sample_sets: np.ndarray | None = None
    seed: int | None = None

    op = "ransac_hf"


@dataclass(frozen=True)
class RansacResult:
    H21: np.ndarray  # (3,3) x2 ~ H21 x1; all NaN when no hypothesis scored above 0
    score_h: float
    inliers_h: np.ndarray  # (N,) bool
    best_iter_h: int  # -1 when no hypothesis scored above 0
    scores_h: np.ndarray  # (iterations,) float64
    counts_h: np.ndarray  # (iterations,) int32 inliers per iteration
    F21: np.ndarray  # (3,3) x2' F21 x1 = 0
    score_f: float
    inliers_f: np.ndarray
    best_iter_f: int
    scores_f: np.ndarray
    counts_f: np.ndarray
    rh: float  # SH / (SH + SF)
    model: str  # "H" if rh > 0.40 else "F" (ORB-SLAM2 Initializer::Initialize)
    backend: str = "numpy"
    kernel_ms: float | None = None
    sample_sets: np.ndarray | None = field(default=None, repr=False)  # the sets actually used

    def to_dict(self) -> dict:
        """JSON-ready: matrices as nested lists, masks as lists of 0/1."""

        def mat(m):
            return [[None if not np.isfinite(v) else float(v) for v in row] for row in m]

        return {
            "model": self.model,
            "rh": self.rh,
            "H21": mat(self.H21),
            "score_h": self.score_h,
            "best_iter_h": self.best_iter_h,
            "inliers_h": self.inliers_h.astype(int).tolist(),
            "scores_h": self.scores_h.tolist(),
            "counts_h": self.counts_h.astype(int).tolist(),
            "F21": mat(self.F21),
            "score_f": self.score_f,
            "best_iter_f": self.best_iter_f,
            "inliers_f": self.inliers_f.astype(int).tolist(),
            "scores_f": self.scores_f.tolist(),
            "counts_f": self.counts_f.astype(int).tolist(),
            "backend": self.backend,
            "kernel_ms": self.kernel_ms,
        }


def _as_points(name: str, a, max_n: int, min_n: int) -> np.ndarray:
    """(N,2) finite real array -> float64; anything else is an AccelJobError naming `name`."""
    if a is None:
        raise AccelJobError(f"{name}: missing (expected an (N,2) array)")
    arr = np.asarray(a)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise AccelJobError(f"{name}: dtype {arr.dtype} is not a real number type")
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise AccelJobError(f"{name}: shape {arr.shape}, expected (N, 2)")
    n = arr.shape[0]
    if n < min_n:
        raise AccelJobError(f"{name}: {n} points, at least {min_n} needed")
    if n > max_n:
        raise AccelJobError(f"{name}: {n} points, at most {max_n} supported")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():  # one reduction on the good path; the rows only for the message
        bad = ~np.isfinite(arr).all(axis=1)
        raise AccelJobError(f"{name}: NaN or Inf coordinates at rows {np.flatnonzero(bad)[:10].tolist()}")
    return arr


def _distinct_matches_if_few(x1: np.ndarray, x2: np.ndarray, k: int) -> int | None:
    """None when there are at least k distinct matches (rows of [x1 | x2]), else their number.
    Fast path: the first 16, then 64 matches as a set of tuples (float equality, as numpy's ==;
    np.unique over all of them costs ~1 ms per 2000-match job); np.unique only when those heads
    hold fewer than k."""
    for head in (16, 64):
        if len(set(zip(map(tuple, x1[:head].tolist()), map(tuple, x2[:head].tolist())))) >= k:
            return None
        if head >= x1.shape[0]:
            break
    distinct = np.unique(np.hstack([x1, x2]), axis=0).shape[0]
    return None if distinct >= k else distinct


def _check_deviation(name: str, p: np.ndarray) -> None:
    """Zero mean absolute deviation makes eq. 4 divide by zero: a job error, not an Inf."""
    # column sums as products with a ones vector: a reduction over axis 0 of an (N,2) array is a
    # strided per-row loop in numpy (~30 us per 2000 rows), the product one BLAS call (~3 us)
    ones = np.ones(p.shape[0])
    dev = ones @ np.abs(p - (ones @ p) / p.shape[0])
    for axis, d in zip("xy", dev):
        if not d > 0:
            raise AccelJobError(f"{name}: zero deviation in {axis} (all points have the same {axis})")


def _check_not_collinear(name: str, p: np.ndarray) -> None:
    """All points on one line make every H and F hypothesis degenerate: say so instead of scoring 0."""
    c = p - p.mean(axis=0)
    c = c / np.abs(c).max()
    cov = c.T @ c  # 2x2: its smaller eigenvalue is ~0 exactly when the points are collinear
    ev = np.linalg.eigvalsh(cov)
    if ev[0] <= 1e-18 * max(ev[1], 1e-300):
        raise AccelJobError(f"{name}: all points are collinear")


def _check_spread(names: tuple[str, ...], ps: tuple[np.ndarray, ...]) -> None:
    """_check_deviation then _check_not_collinear for each frame (same rules, same messages), for
    all frames at once: the coordinates as rows of one (2 frames, N) array, so every reduction runs
    along contiguous memory (reducing (frames, N, 2) over N took ~0.1 ms a pass), and one batched
    eigvalsh of the 2x2 covariances instead of one per frame."""
    c = np.empty((2 * len(ps), ps[0].shape[0]))  # C order (np.concatenate of .T views keeps F order)
    for f, p in enumerate(ps):
        c[2 * f : 2 * f + 2] = p.T  # rows x1, y1, x2, y2, ...
    c -= c.mean(axis=1, keepdims=True)
    a = np.abs(c)
    if not (a.sum(axis=1) > 0).all():  # some frame has zero deviation: report in frame order, one by one
        for name, q in zip(names, ps):
            _check_deviation(name, q)
            _check_not_collinear(name, q)
    m = a.reshape(len(ps), -1).max(axis=1)  # per frame, as _check_not_collinear scales
    c /= np.repeat(m, 2)[:, None]
    g = c @ c.T  # (2 frames)^2 products; the per-frame 2x2 blocks are the covariances
    cov = np.stack([g[2 * f : 2 * f + 2, 2 * f : 2 * f + 2] for f in range(len(ps))])
    ev = np.linalg.eigvalsh(cov)  # (frames, 2), ascending
    for name, e in zip(names, ev):
        if e[0] <= 1e-18 * max(e[1], 1e-300):
            raise AccelJobError(f"{name}: all points are collinear")


def validate_normalize(job: NormalizeJob) -> tuple[np.ndarray, np.ndarray | None]:
    if not isinstance(job, NormalizeJob):
        raise AccelJobError(f"expected a NormalizeJob, got {type(job).__name__}")
    p1 = _as_points("normalize job points1", job.points1, MAX_NORMALIZE_POINTS, 2)
    _check_deviation("normalize job points1", p1)
    p2 = None
    if job.points2 is not None:
        p2 = _as_points("normalize job points2", job.points2, MAX_NORMALIZE_POINTS, 2)
        _check_deviation("normalize job points2", p2)
    return p1, p2


def _as_sets(sets, n: int, iterations: int | None) -> np.ndarray:
    arr = np.asarray(sets)
    if not np.issubdtype(arr.dtype, np.integer):
        raise AccelJobError(f"ransac job sample_sets: dtype {arr.dtype}, expected integers")
    if arr.ndim != 2 or arr.shape[1] != SAMPLE_SIZE or arr.shape[0] < 1:
        raise AccelJobError(f"ransac job sample_sets: shape {arr.shape}, expected (iterations, 8)")
    if iterations is not None and arr.shape[0] != iterations:
        raise AccelJobError(f"ransac job sample_sets: {arr.shape[0]} rows but iterations={iterations}")
    if arr.shape[0] > MAX_RANSAC_ITERATIONS:
        raise AccelJobError(f"ransac job sample_sets: {arr.shape[0]} rows, at most {MAX_RANSAC_ITERATIONS}")
    out = (arr < 0) | (arr >= n)
    if out.any():
        r, c = np.argwhere(out)[0]
        raise AccelJobError(
            f"ransac job sample_sets: index {int(arr[r, c])} at set {int(r)} is out of range for {n} matches"
        )
    srt = np.sort(arr, axis=1)
    rep = (srt[:, 1:] == srt[:, :-1]).any(axis=1)
    if rep.any():
        r = int(np.flatnonzero(rep)[0])
        raise AccelJobError(f"ransac job sample_sets: set {r} repeats an index: {arr[r].tolist()}")
    return arr.astype(np.int32)


class RansacInputs(NamedTuple):
    """A ransac job's fields as checked by validate_ransac_inputs: what a device needs before its
    first command. sets holds explicit sample sets (checked); None means draw them from seed."""

    x1: np.ndarray  # (N,2) float64, finite
    x2: np.ndarray
    sigma: float
    iterations: int
    sets: np.ndarray | None  # (iterations, 8) int32, indices in range and distinct per set
    seed: int | None


def validate_ransac_inputs(job: RansacJob) -> RansacInputs:
    """The checks a device needs before it may run the job: types, shapes, finite coordinates,
    sigma, iterations, seed, sample-set indices (so no kernel reads out of bounds). The scene
    checks that only decide whether the answer would mean anything (check_ransac_scene) are left
    out, so a device backend can run them while its kernels work; validate_ransac runs both.

    A job that fails here and would also fail a scene check reports the scene error, as one pass
    over all the checks in their documented order does."""
    if not isinstance(job, RansacJob):
        raise AccelJobError(f"expected a RansacJob, got {type(job).__name__}")
    x1 = _as_points("ransac job x1", job.x1, MAX_RANSAC_MATCHES, SAMPLE_SIZE)
    x2 = _as_points("ransac job x2", job.x2, MAX_RANSAC_MATCHES, SAMPLE_SIZE)
    if x1.shape != x2.shape:
        raise AccelJobError(f"ransac job: x1 has {x1.shape[0]} points but x2 has {x2.shape[0]}")
    try:
        sigma, iterations, sets, seed = _ransac_parameters(job, x1.shape[0])
    except AccelJobError:
        check_ransac_scene(x1, x2)  # the scene's errors come first in the order of the checks
        raise
    return RansacInputs(x1, x2, sigma, iterations, sets, seed)


def _ransac_parameters(job: RansacJob, n: int) -> tuple[float, int, np.ndarray | None, int | None]:
    """-> (sigma, iterations, explicit sets or None, seed or None) of a job with n matches."""
    try:
        sigma = float(job.sigma)
    except (TypeError, ValueError):
        raise AccelJobError(f"ransac job sigma: {job.sigma!r} is not a number") from None
    if not (np.isfinite(sigma) and sigma > 0):
        raise AccelJobError(f"ransac job sigma: {sigma} must be finite and > 0")
    it = job.iterations
    if it is not None and (isinstance(it, bool) or not isinstance(it, (int, np.integer))):
        raise AccelJobError(f"ransac job iterations: {it!r} is not an integer")
    if job.sample_sets is not None:
        sets = _as_sets(job.sample_sets, n, None if it is None else int(it))
        return sigma, sets.shape[0], sets, None
    if it is None or not 1 <= int(it) <= MAX_RANSAC_ITERATIONS:
        raise AccelJobError(f"ransac job iterations: {it}, expected 1..{MAX_RANSAC_ITERATIONS}")
    seed = job.seed
    if seed is None:
        raise AccelJobError("ransac job: give sample_sets or a seed (nothing random is implicit)")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise AccelJobError(f"ransac job seed: {seed!r}, expected a non-negative integer")
    return sigma, int(it), None, int(seed)


def check_ransac_scene(x1: np.ndarray, x2: np.ndarray) -> None:
    """The scene checks of a ransac job (x1, x2 as validate_ransac_inputs returns them): at least 8
    distinct matches, nonzero deviation in x and y, points not all collinear, per frame. They
    decide whether RANSAC can mean anything; no kernel depends on them to stay in bounds."""
    distinct = _distinct_matches_if_few(x1, x2, SAMPLE_SIZE)
    if distinct is not None:
        raise AccelJobError(f"ransac job: only {distinct} distinct matches (duplicated points), at least 8 needed")
    _check_spread(("ransac job x1", "ransac job x2"), (x1, x2))


def ransac_sets(inputs: RansacInputs) -> np.ndarray:
    """The job's sample sets: the explicit ones, else the specified generator's draw from the seed."""
    from hetslam.accel.sampling import sample_sets

    if inputs.sets is not None:
        return inputs.sets
    return sample_sets(inputs.x1.shape[0], inputs.iterations, inputs.seed)


def validate_ransac(job: RansacJob) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """-> (x1, x2, sets (it,8) int32, sigma) or AccelJobError naming what is wrong: every check,
    in one call (validate_ransac_inputs, then check_ransac_scene), then the sample sets."""
    inputs = validate_ransac_inputs(job)
    check_ransac_scene(inputs.x1, inputs.x2)
    return inputs.x1, inputs.x2, ransac_sets(inputs), inputs.sigma


# --- orb_extract: ORB-SLAM2's ORB extractor as a job ---------------------------------------------

ORB_EDGE = 19  # ORB-SLAM2's EDGE_THRESHOLD: no keypoint nearer the level border than this
ORB_MIN_LEVEL_SIDE = 2 * ORB_EDGE + 1  # the smallest level side that still has a FAST region
MAX_ORB_SIDE = 8192  # image side; keeps every level offset and corner index inside int32
MAX_ORB_FEATURES = 100_000
MAX_ORB_LEVELS = 32
MAX_ORB_SCALE = 4.0


@dataclass(frozen=True)
class OrbJob:
    """A uint8 gray image (H,W) and ORB-SLAM2's extractor settings (ORBextractor.nFeatures,
    scaleFactor, nLevels, iniThFAST, minThFAST)."""

    image: np.ndarray
    n_features: int = 2000
    scale_factor: float = 1.2
    n_levels: int = 8
    ini_th_fast: int = 20
    min_th_fast: int = 7

    op = "orb_extract"

    def settings(self) -> tuple[int, float, int, int, int]:
        return (self.n_features, self.scale_factor, self.n_levels, self.ini_th_fast, self.min_th_fast)


@dataclass(frozen=True)
class OrbResult:
    """Keypoints in ORB-SLAM2's order (level by level, row-major within a level)."""

    uv: np.ndarray  # (N,2) float64 level-0 pixels (features.pyramid.level_to_image)
    octave: np.ndarray  # (N,) int32 pyramid level
    angle: np.ndarray  # (N,) float64 degrees in [0, 360), intensity centroid
    response: np.ndarray  # (N,) float64 FAST score
    size: np.ndarray  # (N,) float64 patch diameter at level 0
    desc: np.ndarray  # (N,32) uint8 rBRIEF
    backend: str = "numpy"
    kernel_ms: float | None = None  # device time from profiling events, where a backend has them

    def __len__(self) -> int:
        return len(self.uv)

    def to_keypoints(self):
        """The result as hetslam.features.Keypoints (what the tracker consumes)."""
        from hetslam.features.keypoints import Keypoints  # features is a sibling layer, imported lazily

        return Keypoints(uv=self.uv, octave=self.octave, angle=self.angle, response=self.response, size=self.size,
                         desc=self.desc)  # fmt: skip

    def to_dict(self) -> dict:
        """JSON-ready: arrays as lists, descriptors as 64-digit hex strings."""
        return {
            "n": len(self.uv),
            "uv": self.uv.tolist(),
            "octave": self.octave.astype(int).tolist(),
            "angle": self.angle.tolist(),
            "response": self.response.tolist(),
            "size": self.size.tolist(),
            "desc": [bytes(d).hex() for d in self.desc],
            "backend": self.backend,
            "kernel_ms": self.kernel_ms,
        }


class OrbInputs(NamedTuple):
    """An orb job's fields as validate_orb returns them."""

    image: np.ndarray  # (H,W) uint8, C-contiguous
    n_features: int
    scale_factor: float
    n_levels: int
    ini_th_fast: int
    min_th_fast: int

    def settings(self) -> tuple[int, float, int, int, int]:
        return (self.n_features, self.scale_factor, self.n_levels, self.ini_th_fast, self.min_th_fast)


def _orb_int(name: str, v, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise AccelJobError(f"orb job {name}: {v!r} is not an integer")
    if not lo <= int(v) <= hi:
        raise AccelJobError(f"orb job {name}: {int(v)}, expected {lo}..{hi}")
    return int(v)


def validate_orb(job: OrbJob) -> OrbInputs:
    """-> the checked image and settings, or an AccelJobError naming the field: the image must be
    a non-empty (H,W) uint8 array whose smallest pyramid level (cvRound(side / scale**(levels-1)))
    is at least ORB_MIN_LEVEL_SIDE px each way; settings as ORB-SLAM2 allows them, within sane
    bounds (0 < minThFAST <= iniThFAST < 256)."""
    if not isinstance(job, OrbJob):
        raise AccelJobError(f"expected an OrbJob, got {type(job).__name__}")
    n_features = _orb_int("n_features", job.n_features, 1, MAX_ORB_FEATURES)
    sf = job.scale_factor
    if isinstance(sf, bool) or not isinstance(sf, (int, float, np.integer, np.floating)):
        raise AccelJobError(f"orb job scale_factor: {sf!r} is not a number")
    sf = float(sf)
    if not (np.isfinite(sf) and 1.0 < sf <= MAX_ORB_SCALE):
        raise AccelJobError(f"orb job scale_factor: {sf}, expected > 1 and <= {MAX_ORB_SCALE}")
    n_levels = _orb_int("n_levels", job.n_levels, 1, MAX_ORB_LEVELS)
    ini = _orb_int("ini_th_fast", job.ini_th_fast, 1, 255)
    mn = _orb_int("min_th_fast", job.min_th_fast, 1, 255)
    if mn > ini:
        raise AccelJobError(f"orb job min_th_fast: {mn} > ini_th_fast {ini} (the fallback threshold must be the lower)")
    img = job.image
    if img is None:
        raise AccelJobError("orb job image: missing (expected an (H,W) uint8 array)")
    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise AccelJobError(f"orb job image: dtype {img.dtype}, expected uint8 gray")
    if img.ndim != 2:
        raise AccelJobError(f"orb job image: shape {img.shape}, expected (H, W) gray")
    h, w = img.shape
    if h == 0 or w == 0:
        raise AccelJobError(f"orb job image: empty ({h}x{w})")
    if max(h, w) > MAX_ORB_SIDE:
        raise AccelJobError(f"orb job image: {w}x{h}, at most {MAX_ORB_SIDE} px a side")
    top = float(sf ** np.arange(n_levels, dtype=np.float64)[-1])  # as features.pyramid.level_scales
    tw, th = int(np.floor(w / top + 0.5)), int(np.floor(h / top + 0.5))  # cvRound, as features.pyramid
    if min(tw, th) < ORB_MIN_LEVEL_SIDE:
        raise AccelJobError(
            f"orb job image: {w}x{h} is too small for {n_levels} levels at scale {sf:g} (level {n_levels - 1} "
            f"would be {tw}x{th}, at least {ORB_MIN_LEVEL_SIDE}x{ORB_MIN_LEVEL_SIDE} needed)"
        )
    return OrbInputs(np.ascontiguousarray(img), n_features, sf, n_levels, ini, mn)
