"""Checks of a job's result that a client runs before it uses an answer it did not compute.

A remote worker is not trusted: its answer is checked on the host, cheaply, against the job that
was sent. Each check costs a small part of the job itself:
- ransac_hf: shapes and dtypes; the claimed best iterations are the first maxima of the claimed
  scores, rh and the model follow from them; the best H and F are re-scored on the matches and the
  scores and inlier masks compared with the claims; and a few iterations (both best ones and two
  drawn at random) are re-fitted from their sample sets and re-scored, so a model that was not the
  sample set's fit (an identity or a transposed matrix) fails even when its score is honest.
- normalize: shapes, finite values, T of the form of eq. 5 (a scale and a shift per axis), the
  normalized points equal T applied to the points on a sample of rows, zero mean and unit mean
  absolute deviation.
- orb_extract: counts (every array as long as the others, at most what the settings allow),
  dtypes and shapes, keypoints inside the image and the pyramid, angles in [0, 360), finite
  non-negative responses, sizes ORB-SLAM2's PATCH_SIZE * scale**octave, octaves in level order.
  The descriptors themselves are not recomputed (that is the job).

Tolerances are the project's backend agreement rule (tests/unit/accel_helpers.py): scores within
1e-3 relative, inlier masks differing in at most 0.1 % of the matches (float32 devices).
A failed check raises AccelResultError naming the field.
"""

from __future__ import annotations

import numpy as np

from hetslam.accel.errors import AccelResultError
from hetslam.accel.jobs import (
    ORB_EDGE,
    NormalizeJob,
    NormalizeResult,
    OrbJob,
    OrbResult,
    RansacJob,
    RansacResult,
    ransac_sets,
    validate_normalize,
    validate_orb,
    validate_ransac_inputs,
)

SCORE_RTOL = 1e-3
MASK_FRACTION = 1e-3
RH_THRESHOLD = 0.40  # ORB-SLAM2 Initializer::Initialize
SPOT_ITERATIONS = 2  # iterations re-fitted at random, besides the two best ones
NORMALIZE_SAMPLE_ROWS = 64
ORB_PATCH_SIZE = 31  # features.orientation.PATCH_SIZE (accel imports nothing of features)
ORB_DESCRIPTOR_BYTES = 32


def _fail(op: str, what: str) -> None:
    raise AccelResultError(f"{op} result {what}")


def _array(op: str, name: str, a, shape: tuple, dtype=None) -> np.ndarray:
    """a as an ndarray of `shape` (None: any length on that axis) and dtype kind, else AccelResultError."""
    if not isinstance(a, np.ndarray):
        _fail(op, f"{name}: {type(a).__name__}, expected an array")
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        _fail(op, f"{name}: shape {a.shape}, expected {tuple('N' if s is None else s for s in shape)}")
    if dtype is not None and a.dtype != dtype:
        _fail(op, f"{name}: dtype {a.dtype}, expected {np.dtype(dtype)}")
    return a


def _close(claimed: float, actual: float) -> bool:
    return abs(claimed - actual) <= SCORE_RTOL * max(abs(claimed), abs(actual)) + 1e-6


def check_result(job, result, rng: np.random.Generator | None = None) -> None:
    """AccelResultError unless `result` is a plausible answer to `job` (see the module's doc)."""
    if isinstance(job, RansacJob):
        check_ransac_result(job, result, rng)
    elif isinstance(job, NormalizeJob):
        check_normalize_result(job, result, rng)
    elif isinstance(job, OrbJob):
        check_orb_result(job, result)
    else:
        raise AccelResultError(f"no result check for a {type(job).__name__}")


def check_ransac_result(job: RansacJob, res, rng: np.random.Generator | None = None) -> None:
    from hetslam.accel import reference as ref

    op = "ransac_hf"
    if not isinstance(res, RansacResult):
        _fail(op, f"is a {type(res).__name__}, expected a RansacResult")
    inputs = validate_ransac_inputs(job)
    x1, x2, sigma, it = inputs.x1, inputs.x2, inputs.sigma, inputs.iterations
    n = x1.shape[0]
    for side in ("h", "f"):
        _array(op, f"scores_{side}", getattr(res, f"scores_{side}"), (it,))
        _array(op, f"counts_{side}", getattr(res, f"counts_{side}"), (it,))
        _array(op, f"inliers_{side}", getattr(res, f"inliers_{side}"), (n,), np.bool_)
        _array(op, f"{side.upper()}21", getattr(res, f"{side.upper()}21"), (3, 3))
        scores = getattr(res, f"scores_{side}")
        if not np.isfinite(scores).all() or (scores < 0).any():
            _fail(op, f"scores_{side}: negative or non-finite scores")
        best = getattr(res, f"best_iter_{side}")
        if best != ref.best_iteration(scores):
            _fail(op, f"best_iter_{side}: {best}, but the first maximum of scores_{side} is {ref.best_iteration(scores)}")
        claimed = getattr(res, f"score_{side}")
        if best >= 0 and claimed != float(scores[best]):
            _fail(op, f"score_{side}: {claimed} is not scores_{side}[{best}] = {float(scores[best])}")
    sh, sf = res.score_h, res.score_f
    if not sh + sf > 0 or abs(res.rh - sh / (sh + sf)) > 1e-9:
        _fail(op, f"rh: {res.rh}, but score_h / (score_h + score_f) = {sh / (sh + sf) if sh + sf > 0 else 'undefined'}")
    if res.model != ("H" if res.rh > RH_THRESHOLD else "F"):
        _fail(op, f"model: {res.model!r} for rh {res.rh:.4f}")

    # the best models, re-scored on every match (two models: a few hundred microseconds)
    max_diff = int(MASK_FRACTION * n) + 1
    for side, best, check, models in (
        ("h", res.best_iter_h, ref.check_homography, lambda: (res.H21[None], np.linalg.inv(res.H21)[None])),
        ("f", res.best_iter_f, ref.check_fundamental, lambda: (res.F21[None],)),
    ):
        if best < 0:
            continue
        mats = models() if np.isfinite(getattr(res, f"{side.upper()}21")).all() else None
        if mats is None:
            _fail(op, f"{side.upper()}21: not finite for best iteration {best}")
        score, inl = check(*mats, x1, x2, sigma)
        if not _close(getattr(res, f"score_{side}"), float(score[0])):
            _fail(op, f"score_{side}: claimed {getattr(res, f'score_{side}'):.3f}, the {side.upper()}21 sent scores "
                      f"{float(score[0]):.3f} on the job's matches")  # fmt: skip
        diff = int((inl[0] != getattr(res, f"inliers_{side}")).sum())
        if diff > max_diff:
            _fail(op, f"inliers_{side}: {diff} of {n} differ from the {side.upper()}21 sent (at most {max_diff})")

    # a few iterations re-fitted from their sample sets and re-scored
    rng = rng if rng is not None else np.random.default_rng()
    picks = {i for i in (res.best_iter_h, res.best_iter_f) if i >= 0}
    picks.update(int(i) for i in rng.choice(it, size=min(SPOT_ITERATIONS, it), replace=False))
    idx = np.array(sorted(picks))
    sets = ref.canonical_sets(ransac_sets(inputs)[idx])
    p1n, T1 = ref.normalize_points(x1)
    p2n, T2 = ref.normalize_points(x2)
    H21s, H12s, valid_h = ref.homography_hypotheses(p1n, p2n, T1, T2, sets)
    F21s, valid_f = ref.fundamental_hypotheses(p1n, p2n, T1, T2, sets)
    for side, check, models, valid in (("h", ref.check_homography, (H21s, H12s), valid_h),
                                       ("f", ref.check_fundamental, (F21s,), valid_f)):  # fmt: skip
        scores, counts = np.zeros(idx.size), np.zeros(idx.size, dtype=np.int64)
        if valid.any():
            sc, inl = check(*[m[valid] for m in models], x1, x2, sigma)
            scores[valid], counts[valid] = sc, inl.sum(axis=1)
        claimed_s, claimed_c = getattr(res, f"scores_{side}")[idx], getattr(res, f"counts_{side}")[idx]
        for k, i in enumerate(idx.tolist()):
            if not _close(float(claimed_s[k]), float(scores[k])):
                _fail(op, f"scores_{side}[{i}]: claimed {float(claimed_s[k]):.3f}, the fit of sample set {i} "
                          f"scores {float(scores[k]):.3f}")  # fmt: skip
            if abs(int(claimed_c[k]) - int(counts[k])) > max_diff:
                _fail(op, f"counts_{side}[{i}]: claimed {int(claimed_c[k])}, the fit of sample set {i} has {int(counts[k])}")


def check_normalize_result(job: NormalizeJob, res, rng: np.random.Generator | None = None) -> None:
    op = "normalize"
    if not isinstance(res, NormalizeResult):
        _fail(op, f"is a {type(res).__name__}, expected a NormalizeResult")
    p1, p2 = validate_normalize(job)
    rng = rng if rng is not None else np.random.default_rng()
    for name, p, pn, T in (("1", p1, res.points1n, res.T1), ("2", p2, res.points2n, res.T2)):
        if p is None:
            if pn is not None or T is not None:
                _fail(op, f"points{name}n: sent for a job without points{name}")
            continue
        _array(op, f"points{name}n", pn, p.shape)
        _array(op, f"T{name}", T, (3, 3))
        if not (np.isfinite(pn).all() and np.isfinite(T).all()):
            _fail(op, f"points{name}n / T{name}: not finite")
        if T[0, 1] != 0 or T[1, 0] != 0 or not np.array_equal(T[2], [0.0, 0.0, 1.0]) or not (T[0, 0] > 0 and T[1, 1] > 0):
            _fail(op, f"T{name}: {T.tolist()} is not a positive scale and a shift per axis (eq. 5)")
        rows = rng.choice(p.shape[0], size=min(NORMALIZE_SAMPLE_ROWS, p.shape[0]), replace=False)
        want = p[rows] * np.diag(T)[:2] + T[:2, 2]
        scale = 1.0 + np.abs(want).max()
        if np.abs(pn[rows] - want).max() > 1e-6 * scale:
            _fail(op, f"points{name}n: not T{name} applied to points{name}")
        if np.abs(pn.mean(axis=0)).max() > 1e-6 or np.abs(np.abs(pn).mean(axis=0) - 1.0).max() > 1e-6:
            _fail(op, f"points{name}n: mean {pn.mean(axis=0).tolist()}, mean absolute deviation "
                      f"{np.abs(pn).mean(axis=0).tolist()} (expected 0 and 1)")  # fmt: skip


def orb_max_keypoints(n_features: int, n_levels: int) -> int:
    """The most keypoints an extraction may return: ORB-SLAM2's octree distribution can overshoot
    a level's quota by the nodes of its last split (up to 3 per level), so a little above n_features."""
    return n_features + 4 * n_levels


def check_orb_result(job: OrbJob, res) -> None:
    op = "orb_extract"
    if not isinstance(res, OrbResult):
        _fail(op, f"is a {type(res).__name__}, expected an OrbResult")
    inputs = validate_orb(job)
    h, w = inputs.image.shape
    n = len(res.uv) if isinstance(res.uv, np.ndarray) else -1
    _array(op, "uv", res.uv, (None, 2), np.float64)
    _array(op, "octave", res.octave, (n,), np.int32)
    for name in ("angle", "response", "size"):
        _array(op, name, getattr(res, name), (n,), np.float64)
    _array(op, "desc", res.desc, (n, ORB_DESCRIPTOR_BYTES), np.uint8)
    most = orb_max_keypoints(inputs.n_features, inputs.n_levels)
    if n > most:
        _fail(op, f"count: {n} keypoints, at most {most} for n_features {inputs.n_features}")
    if n == 0:
        return
    if not np.isfinite(res.uv).all():
        _fail(op, "uv: not finite")
    margin = ORB_EDGE - 3  # ORB-SLAM2 looks for corners from EDGE_THRESHOLD - 3 px of each level's border
    lo, hi_u, hi_v = res.uv.min(axis=0), res.uv[:, 0].max(), res.uv[:, 1].max()
    if lo.min() < 0 or hi_u > w - 1 or hi_v > h - 1:
        _fail(op, f"uv: keypoints outside the {w}x{h} image (u {lo[0]:.1f}..{hi_u:.1f}, v {lo[1]:.1f}..{hi_v:.1f})")
    if res.octave.min() < 0 or res.octave.max() >= inputs.n_levels:
        _fail(op, f"octave: levels {int(res.octave.min())}..{int(res.octave.max())}, the job has {inputs.n_levels}")
    if (np.diff(res.octave) < 0).any():
        _fail(op, "octave: keypoints not in level order")
    scale = inputs.scale_factor ** res.octave.astype(np.float64)
    if (res.uv.min(axis=1) < margin - 1).any():
        _fail(op, f"uv: keypoints nearer the border than ORB-SLAM2's {margin} px")
    if not ((res.angle >= 0) & (res.angle < 360)).all():
        _fail(op, "angle: values outside [0, 360)")
    if not (np.isfinite(res.response).all() and (res.response >= 0).all()):
        _fail(op, "response: negative or non-finite FAST scores")
    if not np.array_equal(res.size, np.floor(ORB_PATCH_SIZE * scale)):
        _fail(op, f"size: not PATCH_SIZE ({ORB_PATCH_SIZE}) * scale_factor**octave")
