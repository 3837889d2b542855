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
    prepare_check(job, rng).check(result)


def prepare_check(job, rng: np.random.Generator | None = None):
    """The part of a job's check that needs no result (the job's inputs as arrays, the spot-checked
    iterations drawn and re-fitted), done once per job; `.check(result)` does the rest. The pool
    prepares while the worker computes, so only the second part is on the job's path."""
    if isinstance(job, RansacJob):
        return RansacCheck(job, rng)
    if isinstance(job, NormalizeJob):
        return NormalizeCheck(job, rng)
    if isinstance(job, OrbJob):
        return OrbCheck(job)
    raise AccelResultError(f"no result check for a {type(job).__name__}")


def _column_sums(a: np.ndarray) -> np.ndarray:
    """a (N,k) -> its column sums. A reduction over axis 0 of a C-order (N,2) array costs ~30 us
    for 2000 rows in numpy (a strided, per-row loop); the product with a ones vector is one BLAS
    call (~3 us). The order of the additions differs, far below the checks' 1e-6 tolerances."""
    return np.ones(a.shape[0]) @ a


def _normalize_points(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """reference.normalize_points (ORB-SLAM2's Normalize) with its column sums as BLAS products:
    the same T but for the order of the additions (~1e-16 relative), so a re-fit scores as the
    worker's fit within the checks' tolerance, at a fifth of the time for 2000 points."""
    n = p.shape[0]
    mean = _column_sums(p) / n
    c = p - mean
    s = 1.0 / (_column_sums(np.abs(c)) / n)
    T = np.array([[s[0], 0.0, -mean[0] * s[0]], [0.0, s[1], -mean[1] * s[1]], [0.0, 0.0, 1.0]])
    return c * s, T


class RansacCheck:
    """check_ransac_result in two parts: __init__ validates the job, normalizes its points, draws
    SPOT_ITERATIONS iterations at random and re-fits and re-scores their sample sets (all of which
    the result cannot change); check() verifies the result, re-scoring the best models it sent and
    re-fitting its best iterations' sample sets in one batch per model type."""

    def __init__(self, job: RansacJob, rng: np.random.Generator | None = None):
        from hetslam.accel import reference as ref

        self._ref = ref
        inputs = validate_ransac_inputs(job)
        self.x1, self.x2, self.sigma, self.it = inputs.x1, inputs.x2, inputs.sigma, inputs.iterations
        rng = rng if rng is not None else np.random.default_rng()
        self.drawn = [int(i) for i in rng.choice(self.it, size=min(SPOT_ITERATIONS, self.it), replace=False)]
        self.sets = ransac_sets(inputs)
        self.p1n, self.T1 = _normalize_points(self.x1)
        self.p2n, self.T2 = _normalize_points(self.x2)
        self.homogeneous = (ref._homogeneous_t(self.x1), ref._homogeneous_t(self.x2))  # for every scoring below
        self.refits = self._refit(self.drawn)  # iteration -> (score_h, count_h, score_f, count_f)

    def _refit(self, iterations, sent: tuple | None = None) -> dict:
        """Fit each iteration's sample set as H and as F and score the fits on every match; the
        sent best models (H21, H12, F21 or None) are scored in the same batches -> the fits' scores
        by iteration, plus 'sent': (score_h, inliers_h, score_f, inliers_f) when sent is given."""
        ref = self._ref
        idx = np.array(sorted(iterations), dtype=np.intp)
        out: dict = {}
        n_sent_h = n_sent_f = 0
        if idx.size:
            sets = ref.canonical_sets(self.sets[idx])
            H21s, H12s, valid_h = ref.homography_hypotheses(self.p1n, self.p2n, self.T1, self.T2, sets)
            F21s, valid_f = ref.fundamental_hypotheses(self.p1n, self.p2n, self.T1, self.T2, sets)
        else:
            H21s = H12s = F21s = np.zeros((0, 3, 3))
            valid_h = valid_f = np.zeros(0, dtype=bool)
        hs, h12s, fs = [H21s[valid_h]], [H12s[valid_h]], [F21s[valid_f]]
        if sent is not None:
            if sent[0] is not None:
                hs.insert(0, sent[0][None]), h12s.insert(0, sent[1][None])
                n_sent_h = 1
            if sent[2] is not None:
                fs.insert(0, sent[2][None])
                n_sent_f = 1
        per_side = {}
        for side, check, models, valid, n_sent in (("h", ref.check_homography, (np.concatenate(hs), np.concatenate(h12s)), valid_h, n_sent_h),
                                                   ("f", ref.check_fundamental, (np.concatenate(fs),), valid_f, n_sent_f)):  # fmt: skip
            scores, counts = np.zeros(idx.size), np.zeros(idx.size, dtype=np.int64)
            sent_score = sent_inl = None
            if models[0].shape[0]:
                sc, inl = check(*models, self.x1, self.x2, self.sigma, self.homogeneous)
                if n_sent:
                    sent_score, sent_inl = float(sc[0]), inl[0]
                scores[valid], counts[valid] = sc[n_sent:], inl[n_sent:].sum(axis=1)
            per_side[side] = (scores, counts, sent_score, sent_inl)
        for k, i in enumerate(idx.tolist()):
            out[i] = (float(per_side["h"][0][k]), int(per_side["h"][1][k]), float(per_side["f"][0][k]), int(per_side["f"][1][k]))
        if sent is not None:
            out["sent"] = (per_side["h"][2], per_side["h"][3], per_side["f"][2], per_side["f"][3])
        return out

    def check(self, res) -> None:
        ref = self._ref
        op = "ransac_hf"
        if not isinstance(res, RansacResult):
            _fail(op, f"is a {type(res).__name__}, expected a RansacResult")
        x1, it = self.x1, self.it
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
        for side in ("h", "f"):
            if getattr(res, f"best_iter_{side}") >= 0 and not np.isfinite(getattr(res, f"{side.upper()}21")).all():
                _fail(op, f"{side.upper()}21: not finite for best iteration {getattr(res, f'best_iter_{side}')}")

        # the best iterations' sample sets re-fitted, scored in one batch with the best models sent
        bests = {i for i in (res.best_iter_h, res.best_iter_f) if i >= 0}
        sent = (res.H21 if res.best_iter_h >= 0 else None, np.linalg.inv(res.H21) if res.best_iter_h >= 0 else None,
                res.F21 if res.best_iter_f >= 0 else None)  # fmt: skip
        fits = self._refit(bests - set(self.refits), sent)
        sent_h, inl_h, sent_f, inl_f = fits.pop("sent")

        # the best models, re-scored on every match
        max_diff = int(MASK_FRACTION * n) + 1
        for side, score, inl in (("h", sent_h, inl_h), ("f", sent_f, inl_f)):
            if score is None:
                continue
            if not _close(getattr(res, f"score_{side}"), score):
                _fail(op, f"score_{side}: claimed {getattr(res, f'score_{side}'):.3f}, the {side.upper()}21 sent scores "
                          f"{score:.3f} on the job's matches")  # fmt: skip
            diff = int((inl != getattr(res, f"inliers_{side}")).sum())
            if diff > max_diff:
                _fail(op, f"inliers_{side}: {diff} of {n} differ from the {side.upper()}21 sent (at most {max_diff})")

        # the drawn and the best iterations, re-fitted from their sample sets and re-scored
        fits.update(self.refits)
        for s, side in enumerate(("h", "f")):
            claimed_s, claimed_c = getattr(res, f"scores_{side}"), getattr(res, f"counts_{side}")
            for i in sorted(fits):
                score, count = fits[i][2 * s], fits[i][2 * s + 1]
                if not _close(float(claimed_s[i]), score):
                    _fail(op, f"scores_{side}[{i}]: claimed {float(claimed_s[i]):.3f}, the fit of sample set {i} "
                              f"scores {score:.3f}")  # fmt: skip
                if abs(int(claimed_c[i]) - count) > max_diff:
                    _fail(op, f"counts_{side}[{i}]: claimed {int(claimed_c[i])}, the fit of sample set {i} has {count}")


def check_ransac_result(job: RansacJob, res, rng: np.random.Generator | None = None) -> None:
    RansacCheck(job, rng).check(res)


class NormalizeCheck:
    """check_normalize_result in two parts: __init__ validates the job and draws the sampled rows."""

    def __init__(self, job: NormalizeJob, rng: np.random.Generator | None = None):
        self.points = validate_normalize(job)
        rng = rng if rng is not None else np.random.default_rng()
        self.rows = [None if p is None else rng.choice(p.shape[0], size=min(NORMALIZE_SAMPLE_ROWS, p.shape[0]), replace=False)
                     for p in self.points]  # fmt: skip

    def check(self, res) -> None:
        op = "normalize"
        if not isinstance(res, NormalizeResult):
            _fail(op, f"is a {type(res).__name__}, expected a NormalizeResult")
        for name, p, rows, pn, T in (("1", self.points[0], self.rows[0], res.points1n, res.T1),
                                     ("2", self.points[1], self.rows[1], res.points2n, res.T2)):  # fmt: skip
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
            want = p[rows] * np.diag(T)[:2] + T[:2, 2]
            scale = 1.0 + np.abs(want).max()
            if np.abs(pn[rows] - want).max() > 1e-6 * scale:
                _fail(op, f"points{name}n: not T{name} applied to points{name}")
            mean, mad = _column_sums(pn) / len(pn), _column_sums(np.abs(pn)) / len(pn)
            if np.abs(mean).max() > 1e-6 or np.abs(mad - 1.0).max() > 1e-6:
                _fail(op, f"points{name}n: mean {mean.tolist()}, mean absolute deviation {mad.tolist()} (expected 0 and 1)")


def check_normalize_result(job: NormalizeJob, res, rng: np.random.Generator | None = None) -> None:
    NormalizeCheck(job, rng).check(res)


def orb_max_keypoints(n_features: int, n_levels: int) -> int:
    """The most keypoints an extraction may return: ORB-SLAM2's octree distribution can overshoot
    a level's quota by the nodes of its last split (up to 3 per level), so a little above n_features."""
    return n_features + 4 * n_levels


class OrbCheck:
    """check_orb_result in two parts: __init__ validates the job (its settings and image bounds)."""

    def __init__(self, job: OrbJob):
        self.inputs = validate_orb(job)

    def check(self, res) -> None:
        op = "orb_extract"
        if not isinstance(res, OrbResult):
            _fail(op, f"is a {type(res).__name__}, expected an OrbResult")
        inputs = self.inputs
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
        # per column (1-D reductions: uv.min(axis=0) / axis=1 on (N,2) cost ~80 us each in numpy)
        u, v = res.uv[:, 0], res.uv[:, 1]
        lo_u, lo_v, hi_u, hi_v = u.min(), v.min(), u.max(), v.max()
        if min(lo_u, lo_v) < 0 or hi_u > w - 1 or hi_v > h - 1:
            _fail(op, f"uv: keypoints outside the {w}x{h} image (u {lo_u:.1f}..{hi_u:.1f}, v {lo_v:.1f}..{hi_v:.1f})")
        if res.octave.min() < 0 or res.octave.max() >= inputs.n_levels:
            _fail(op, f"octave: levels {int(res.octave.min())}..{int(res.octave.max())}, the job has {inputs.n_levels}")
        if (np.diff(res.octave) < 0).any():
            _fail(op, "octave: keypoints not in level order")
        scale = inputs.scale_factor ** res.octave.astype(np.float64)
        if min(lo_u, lo_v) < margin - 1:  # some keypoint's smaller coordinate is nearer than the margin
            _fail(op, f"uv: keypoints nearer the border than ORB-SLAM2's {margin} px")
        if not ((res.angle >= 0) & (res.angle < 360)).all():
            _fail(op, "angle: values outside [0, 360)")
        if not (np.isfinite(res.response).all() and (res.response >= 0).all()):
            _fail(op, "response: negative or non-finite FAST scores")
        if not np.array_equal(res.size, np.floor(ORB_PATCH_SIZE * scale)):
            _fail(op, f"size: not PATCH_SIZE ({ORB_PATCH_SIZE}) * scale_factor**octave")


def check_orb_result(job: OrbJob, res) -> None:
    OrbCheck(job).check(res)
