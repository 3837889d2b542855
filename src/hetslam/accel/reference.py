"""numpy references: the map-initialization block, following ORB-SLAM2's Initializer exactly, and
orb_extract, hetslam.features.ORBExtractor as a job (orb_extract at the end of this file).

Vectorized: every iteration's 8-point sample is solved in one batched SVD, and hypotheses are
scored against all matches in chunks of SCORE_CHUNK so the temporaries stay in cache.
Every other backend is checked against this one.
"""

from __future__ import annotations

import threading

import numpy as np

from hetslam.accel.jobs import (
    NormalizeJob, NormalizeResult, OrbJob, OrbResult, RansacJob, RansacResult, validate_normalize, validate_orb,
    validate_ransac,
)  # fmt: skip

TH_H = 5.991  # chi-square 95 %, 2 dof: CheckHomography's test and score
TH_F = 3.841  # chi-square 95 %, 1 dof: CheckFundamental's inlier test
TH_F_SCORE = 5.991  # CheckFundamental scores with the 2-dof threshold (as ORB-SLAM2 does)
RH_THRESHOLD = 0.40  # Initializer::Initialize: H if SH / (SH + SF) > 0.40
# A sample is degenerate when its design matrix A has a null space of dimension > 1, i.e. the
# second-smallest singular value (of 9 for H's 16x9, of 8 for F's 8x9) is tiny relative to the
# matrix's size, ||A||_F = sqrt(sum s_i^2) (within sqrt(9) of the largest singular value; the
# devices get it exactly as a trace): collinear or repeated points. Such a hypothesis scores 0
# instead of being a random guess.
DEGENERATE_SV_RATIO = 1e-6
# |det(Hn)| below this (Hn has unit Frobenius norm) is a singular homography: it scores 0.
SINGULAR_DET = 1e-12
SCORE_CHUNK = 25


def normalize_points(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ORB-SLAM2 Initializer::Normalize: the paper's eqs. 1-5.

    The mean absolute deviation is divided by N as ORB-SLAM2 does (meanDevX /= N); the paper's eq. 2
    prints the bare sum, which would scale points by N and is not what ORB-SLAM2 computes.
    """
    mean = p.mean(axis=0)  # eq. 1
    c = p - mean
    dev = np.abs(c).sum(axis=0) / p.shape[0]  # eq. 2 with ORB-SLAM2's 1/N
    s = 1.0 / dev  # eq. 4
    T = np.array([[s[0], 0.0, -mean[0] * s[0]], [0.0, s[1], -mean[1] * s[1]], [0.0, 0.0, 1.0]])  # eq. 5
    return c * s, T  # eq. 3


def normalize(job: NormalizeJob) -> NormalizeResult:
    p1, p2 = validate_normalize(job)
    p1n, T1 = normalize_points(p1)
    if p2 is None:
        return NormalizeResult(p1n, None, T1, None, backend="numpy")
    p2n, T2 = normalize_points(p2)
    return NormalizeResult(p1n, p2n, T1, T2, backend="numpy")


def canonical_sets(sets: np.ndarray) -> np.ndarray:
    """Indices sorted within each set: the hypothesis is the same, but two sets that are permutations
    of each other then give bitwise the same hypothesis and score, so 'first strictly greater'
    picks the same iteration on every backend."""
    return np.sort(sets, axis=1)


def compute_h_batch(p1: np.ndarray, p2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ComputeH21 (DLT) for a batch: p1, p2 (B,8,2) normalized -> Hn (B,3,3), degenerate (B,) bool."""
    u1, v1 = p1[..., 0], p1[..., 1]
    u2, v2 = p2[..., 0], p2[..., 1]
    z, o = np.zeros_like(u1), np.ones_like(u1)
    row_a = np.stack([z, z, z, -u1, -v1, -o, v2 * u1, v2 * v1, v2], axis=-1)
    row_b = np.stack([u1, v1, o, z, z, z, -u2 * u1, -u2 * v1, -u2], axis=-1)
    A = np.stack([row_a, row_b], axis=2).reshape(p1.shape[0], 16, 9)  # rows 2i, 2i+1 as ORB-SLAM2
    _, s, vt = np.linalg.svd(A, full_matrices=False)
    Hn = vt[:, 8, :].reshape(-1, 3, 3)
    degenerate = s[:, 7] <= DEGENERATE_SV_RATIO * np.sqrt((s**2).sum(axis=1))
    return Hn, degenerate


def compute_f_batch(p1: np.ndarray, p2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ComputeF21 (normalized 8-point) for a batch, rank 2 enforced by zeroing the smallest singular value."""
    u1, v1 = p1[..., 0], p1[..., 1]
    u2, v2 = p2[..., 0], p2[..., 1]
    A = np.stack([u2 * u1, u2 * v1, u2, v2 * u1, v2 * v1, v2, u1, v1, np.ones_like(u1)], axis=-1)  # (B,8,9)
    _, s, vt = np.linalg.svd(A, full_matrices=True)
    Fpre = vt[:, 8, :].reshape(-1, 3, 3)
    degenerate = s[:, 7] <= DEGENERATE_SV_RATIO * np.sqrt((s**2).sum(axis=1))
    u, w, vt3 = np.linalg.svd(Fpre)
    w[:, 2] = 0.0
    Fn = u @ (w[:, :, None] * vt3)
    return Fn, degenerate


def _homogeneous_t(x: np.ndarray) -> np.ndarray:
    """(N,2) -> (3,N) homogeneous columns, for batched matrix products."""
    return np.vstack([x.T, np.ones(x.shape[0])])


def _transfer_chi2(H: np.ndarray, src: np.ndarray, dst: np.ndarray, inv_sigma2: float, src_h=None) -> np.ndarray:
    """(C,N) squared distance between dst and H*src, over sigma^2 (NaN/Inf where H sends a point to infinity).
    src_h: _homogeneous_t(src) when the caller has it already."""
    p = H @ (_homogeneous_t(src) if src_h is None else src_h)  # (C,3,N), one batched BLAS product
    winv = 1.0 / p[:, 2]
    du = p[:, 0] * winv
    du -= dst[:, 0]
    dv = p[:, 1] * winv
    dv -= dst[:, 1]
    du *= du
    dv *= dv
    du += dv
    du *= inv_sigma2
    return du


def _score_side(chi: np.ndarray, th_test: float, th_score: float) -> tuple[np.ndarray, np.ndarray]:
    inside = chi <= th_test  # False for NaN: a point sent to infinity is outside
    return np.where(inside, th_score - chi, 0.0).sum(axis=1), inside


def check_homography(H21: np.ndarray, H12: np.ndarray, x1, x2, sigma: float, homogeneous=None):
    """CheckHomography for a chunk (C,3,3): -> scores (C,), inliers (C,N).

    score += th - chi2 for each direction within th; a match is an inlier only if both are.
    A non-finite chi2 (point mapped to infinity) counts as outside, where ORB-SLAM2 would add NaN.
    homogeneous: (_homogeneous_t(x1), _homogeneous_t(x2)) when the caller scores several chunks.
    """
    inv_s2 = 1.0 / (sigma * sigma)
    h1, h2 = homogeneous or (None, None)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        s1, in1 = _score_side(_transfer_chi2(H12, x2, x1, inv_s2, h2), TH_H, TH_H)  # x2 into image 1
        s2, in2 = _score_side(_transfer_chi2(H21, x1, x2, inv_s2, h1), TH_H, TH_H)  # x1 into image 2
    return s1 + s2, in1 & in2


def _line_chi2(lines: np.ndarray, pts: np.ndarray, inv_sigma2: float) -> np.ndarray:
    """(C,3,N) lines (a,b,c), points (N,2) -> (a u + b v + c)^2 / (a^2 + b^2) / sigma^2."""
    num = lines[:, 0] * pts[:, 0]
    num += lines[:, 1] * pts[:, 1]
    num += lines[:, 2]
    num *= num
    den = lines[:, 0] * lines[:, 0]
    den += lines[:, 1] * lines[:, 1]
    num /= den
    num *= inv_sigma2
    return num


def check_fundamental(F21: np.ndarray, x1, x2, sigma: float, homogeneous=None):
    """CheckFundamental for a chunk (C,3,3): point-to-epipolar-line distance^2 / sigma^2 in both images,
    inlier test at 3.841, score += 5.991 - chi2. homogeneous: as for check_homography."""
    inv_s2 = 1.0 / (sigma * sigma)
    h1, h2 = homogeneous or (_homogeneous_t(x1), _homogeneous_t(x2))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        l2 = F21 @ h1  # l2 = F21 x1, lines in image 2
        s1, in1 = _score_side(_line_chi2(l2, x2, inv_s2), TH_F, TH_F_SCORE)
        l1 = np.swapaxes(F21, 1, 2) @ h2  # l1 = x2' F21, lines in image 1
        s2, in2 = _score_side(_line_chi2(l1, x1, inv_s2), TH_F, TH_F_SCORE)
    return s1 + s2, in1 & in2


def _inverse_t(T: np.ndarray) -> np.ndarray:
    return np.array([[1 / T[0, 0], 0, -T[0, 2] / T[0, 0]], [0, 1 / T[1, 1], -T[1, 2] / T[1, 1]], [0, 0, 1.0]])


def homography_hypotheses(p1n, p2n, T1, T2, sets):
    """-> H21 (it,3,3), H12 (it,3,3), valid (it,) bool: H21 = inv(T2) Hn T1, H12 = inv(H21)."""
    Hn, degenerate = compute_h_batch(p1n[sets], p2n[sets])
    det = np.linalg.det(Hn)
    valid = ~degenerate & (np.abs(det) > SINGULAR_DET)
    H21 = _inverse_t(T2) @ Hn @ T1
    H12 = np.full_like(H21, np.nan)
    if valid.any():
        H12[valid] = np.linalg.inv(H21[valid])
    return H21, H12, valid


def fundamental_hypotheses(p1n, p2n, T1, T2, sets):
    """-> F21 (it,3,3), valid (it,) bool: F21 = T2^T Fn T1."""
    Fn, degenerate = compute_f_batch(p1n[sets], p2n[sets])
    return T2.T @ Fn @ T1, ~degenerate


def _score_all(check, models, valid, x1, x2, sigma):
    it = models[0].shape[0]
    scores = np.zeros(it)
    counts = np.zeros(it, dtype=np.int32)
    idx = np.flatnonzero(valid)
    for s in range(0, idx.size, SCORE_CHUNK):
        c = idx[s : s + SCORE_CHUNK]
        sc, inl = check(*[m[c] for m in models], x1, x2, sigma)
        scores[c] = sc
        counts[c] = inl.sum(axis=1)
    return scores, counts


def best_iteration(scores: np.ndarray) -> int:
    """ORB-SLAM2 keeps the first iteration whose score is strictly greater than the best so far,
    starting from 0: the first maximum, or -1 when nothing scored above 0."""
    i = int(np.argmax(scores))
    return i if scores[i] > 0 else -1


def assemble_result(x1, x2, sets, sigma, H21s, H12s, F21s, scores_h, counts_h, scores_f, counts_f, backend, kernel_ms=None):
    """Best H / F, their masks (re-scored on the host from the best matrices) and RH.

    Shared by every backend so the selection rule, the masks and RH are computed one way.
    """
    n = x1.shape[0]
    bh, bf = best_iteration(scores_h), best_iteration(scores_f)
    nan33 = np.full((3, 3), np.nan)
    if bh >= 0:
        H21 = H21s[bh]
        _, inl = check_homography(H21[None], H12s[bh][None], x1, x2, sigma)
        inliers_h = inl[0]
    else:
        H21, inliers_h = nan33, np.zeros(n, dtype=bool)
    if bf >= 0:
        F21 = F21s[bf]
        _, inl = check_fundamental(F21[None], x1, x2, sigma)
        inliers_f = inl[0]
    else:
        F21, inliers_f = nan33, np.zeros(n, dtype=bool)
    sh = float(scores_h[bh]) if bh >= 0 else 0.0
    sf = float(scores_f[bf]) if bf >= 0 else 0.0
    if sh + sf <= 0:
        from hetslam.accel.errors import AccelJobError

        raise AccelJobError("ransac job: every H and F hypothesis is degenerate or has no inliers (all scores 0)")
    rh = sh / (sh + sf)
    return RansacResult(
        H21=H21, score_h=sh, inliers_h=inliers_h, best_iter_h=bh, scores_h=scores_h, counts_h=counts_h.astype(np.int32),
        F21=F21, score_f=sf, inliers_f=inliers_f, best_iter_f=bf, scores_f=scores_f, counts_f=counts_f.astype(np.int32),
        rh=rh, model="H" if rh > RH_THRESHOLD else "F", backend=backend, kernel_ms=kernel_ms, sample_sets=sets,
    )  # fmt: skip


def ransac_hf(job: RansacJob) -> RansacResult:
    """FindHomography + FindFundamental over the same sample sets, then RH (ORB-SLAM2 Initialize)."""
    x1, x2, sets, sigma = validate_ransac(job)
    p1n, T1 = normalize_points(x1)
    p2n, T2 = normalize_points(x2)
    cs = canonical_sets(sets)
    H21s, H12s, valid_h = homography_hypotheses(p1n, p2n, T1, T2, cs)
    F21s, valid_f = fundamental_hypotheses(p1n, p2n, T1, T2, cs)
    scores_h, counts_h = _score_all(check_homography, (H21s, H12s), valid_h, x1, x2, sigma)
    scores_f, counts_f = _score_all(check_fundamental, (F21s,), valid_f, x1, x2, sigma)
    return assemble_result(x1, x2, sets, sigma, H21s, H12s, F21s, scores_h, counts_h, scores_f, counts_f, "numpy")


def result_from_device(x1, sets, out: np.ndarray, masks: np.ndarray, backend: str, kernel_ms=None) -> RansacResult:
    """RansacResult from a device backend's packed output, the layout ransac.cl / ransac_hf.cu write:
    out = [scores_h (it) | scores_f | counts_h | counts_f | best_h, best_f, H21 (9), H12 (9), F21 (9)],
    masks = [inliers_h (N) | inliers_f (N)] as 0/1 bytes. The best iterations were picked on the device.
    out and masks must be the job's own (the result keeps views of them, not copies: they are on
    every job's critical path)."""
    it, n = sets.shape[0], x1.shape[0]
    tail = out[4 * it :]
    bh, bf = int(tail[0]), int(tail[1])
    sh = float(out[bh]) if bh >= 0 else 0.0
    sf = float(out[it + bf]) if bf >= 0 else 0.0
    if sh + sf <= 0:
        from hetslam.accel.errors import AccelJobError

        raise AccelJobError("ransac job: every H and F hypothesis is degenerate or has no inliers (all scores 0)")
    rh = sh / (sh + sf)
    counts = out[2 * it : 4 * it].astype(np.int32)  # exact small integers, written as doubles
    inliers = masks[: 2 * n].view(np.bool_)  # 0/1 bytes are numpy's bools
    return RansacResult(
        H21=tail[2:11].reshape(3, 3) if bh >= 0 else np.full((3, 3), np.nan), score_h=sh, inliers_h=inliers[:n],
        best_iter_h=bh, scores_h=out[:it], counts_h=counts[:it],
        F21=tail[20:29].reshape(3, 3) if bf >= 0 else np.full((3, 3), np.nan), score_f=sf, inliers_f=inliers[n:],
        best_iter_f=bf, scores_f=out[it : 2 * it], counts_f=counts[it:], rh=rh, model="H" if rh > RH_THRESHOLD else "F",
        backend=backend, kernel_ms=kernel_ms, sample_sets=sets,
    )  # fmt: skip


_EXTRACTORS = threading.local()  # per thread: cv2's detector objects are not shared between threads


def orb_extractor(settings: tuple[int, float, int, int, int]):
    """The ORBExtractor for (n_features, scale_factor, n_levels, ini_th_fast, min_th_fast), made once
    per thread and settings (it holds the level tables and cv2's FAST and ORB objects)."""
    from hetslam.features.orb_extractor import ORBExtractor

    cache = getattr(_EXTRACTORS, "cache", None)
    if cache is None:
        cache = _EXTRACTORS.cache = {}
    ex = cache.get(settings)
    if ex is None:
        if len(cache) > 8:
            cache.clear()
        ex = cache[settings] = ORBExtractor(*settings)
    return ex


def orb_extract(job: OrbJob) -> OrbResult:
    """ORB-SLAM2's extractor as hetslam.features implements it: the reference every backend matches."""
    inputs = validate_orb(job)
    kp = orb_extractor(inputs.settings()).extract(inputs.image)
    return OrbResult(uv=kp.uv, octave=kp.octave.astype(np.int32), angle=kp.angle, response=kp.response, size=kp.size,
                     desc=kp.desc, backend="numpy")  # fmt: skip
