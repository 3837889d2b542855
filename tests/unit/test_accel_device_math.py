"""The shared device math (kernels/hf_math.cl, used by the OpenCL and CUDA kernels) against numpy's
SVD: the symmetric eigen-solver, the 8x9 null vector and its degeneracy rule, and the H / F
hypotheses of whole sample sets, compared with reference.py up to sign (and scale) to high
precision. Runs the .cl code on the first OpenCL device with double precision (PoCL here)."""

import warnings

import numpy as np
import pytest
from needs import backend_missing, skip_or_fail

from hetslam.accel import reference as R
from hetslam.accel.kernel_sources import kernel_text
from hetslam.accel.opencl_runtime import all_devices, cl, has_fp64
from hetslam.accel.sampling import sample_sets
from hetslam.accel.scenes import two_view_scene

HARNESS = r"""
__kernel void eig(__global const double *Ms, const int n, __global double *vecs, __global int *ok) {
    const int g = get_global_id(0);
    double M[81], v[9];
    for (int i = 0; i < n * n; i++) M[i] = Ms[g * n * n + i];
    ok[g] = smallest_eigvec(M, n, v);
    for (int i = 0; i < n; i++) vecs[g * n + i] = v[i];
}
__kernel void null8x9(__global const double *As, __global double *vecs, __global int *ok) {
    const int g = get_global_id(0);
    double A[72], v[9];
    for (int i = 0; i < 72; i++) A[i] = As[g * 72 + i];
    ok[g] = null_space_is_1d_8x9(A);
    null_vector_8x9(A, v);
    for (int i = 0; i < 9; i++) vecs[g * 9 + i] = v[i];
}
__kernel void hyp(__global const double *ab, __global const double *params, __global double *models, __global int *ok) {
    const int g = get_global_id(0);
    double a[16], b[16], p1[4], p2[4], m[27];
    for (int i = 0; i < 16; i++) { a[i] = ab[g * 32 + i]; b[i] = ab[g * 32 + 16 + i]; }
    for (int k = 0; k < 4; k++) { p1[k] = params[k]; p2[k] = params[4 + k]; }
    ok[2 * g] = homography_hypothesis(a, b, p1, p2, m, m + 9);
    ok[2 * g + 1] = fundamental_hypothesis(a, b, p1, p2, m + 18);
    for (int i = 0; i < 27; i++) models[g * 27 + i] = m[i];
}
"""


def _device():
    devs = [d for d in all_devices() if has_fp64(d)]
    return devs[0] if devs else None


DEV = _device()


@pytest.fixture(scope="module", autouse=True)
def _double_precision_device():
    """Every test here runs .cl code on DEV: without a working OpenCL device with double precision
    they skip with the reason, or fail under HETSLAM_REQUIRE=opencl."""
    if DEV is None:
        why = backend_missing("opencl") or "the working OpenCL devices have no double precision (cl_khr_fp64)"
        skip_or_fail("opencl", f"no OpenCL device with double precision: {why}")


@pytest.fixture(scope="module")
def prog():
    ctx = cl.Context([DEV])
    src = "#pragma OPENCL EXTENSION cl_khr_fp64 : enable\n#define HF_FN inline\n" + kernel_text("hf_math.cl") + HARNESS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ctx, cl.CommandQueue(ctx), cl.Program(ctx, src).build()


def _run(prog, name, inputs, outputs, *scalars):
    ctx, q, p = prog
    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a)) for a in inputs]
    outs = [np.empty(shape, dtype) for shape, dtype in outputs]
    obufs = [cl.Buffer(ctx, mf.WRITE_ONLY, max(o.nbytes, 8)) for o in outs]
    args = bufs[:1] + [np.int32(s) for s in scalars] + bufs[1:] + obufs
    cl.Kernel(p, name)(q, (outs[0].shape[0],), None, *args)
    for o, b in zip(outs, obufs):
        cl.enqueue_copy(q, o, b)
    return outs


def _sign_free_error(got, want):
    """Distance between unit vectors up to sign, per row."""
    got = got / np.linalg.norm(got, axis=-1, keepdims=True)
    want = want / np.linalg.norm(want, axis=-1, keepdims=True)
    return np.minimum(np.linalg.norm(got - want, axis=-1), np.linalg.norm(got + want, axis=-1))


@pytest.mark.parametrize("n", [3, 9])
@pytest.mark.parametrize("grading", [0.0, 3.0, 6.0])
def test_smallest_eigvec_equals_the_last_right_singular_vector(prog, n, grading):
    rng = np.random.default_rng(n * 10 + int(grading))
    A = rng.normal(size=(300, n + 7, n)) * np.logspace(0, -grading, n)  # condition up to 1e6
    vec, ok = _run(prog, "eig", [np.swapaxes(A, 1, 2) @ A], [((300, n), np.float64), ((300,), np.int32)], n)
    _, s, vt = np.linalg.svd(A)
    gap = (s[:, -2] ** 2 - s[:, -1] ** 2) / s[:, 0] ** 2  # the eigenvector's condition
    err = _sign_free_error(vec, vt[:, -1])
    assert np.all(err * gap < 1e-12), (err * gap).max()
    assert np.all(ok == 1)


def test_smallest_eigvec_on_diagonal_and_clustered_spectra(prog):
    """Laguerre's start at a Gershgorin bound that is itself an eigenvalue (diagonal matrices), and
    repeated eigenvalues above the smallest one (Q diag(lam) Q^T with random rotations Q)."""
    rng = np.random.default_rng(11)
    lam = np.array([[0.3, 1, 1, 1, 2, 2, 5, 5, 5], [1e-9, 4, 4, 4, 4, 4, 4, 4, 9], [2, 2.5, 3, 3, 3, 7, 7, 8, 8]])
    Ms, want = [], []
    for lm in lam:
        perm = rng.permutation(9)
        Ms.append(np.diag(lm[perm]))  # diagonal: e = 0, the lower Gershgorin bound is the eigenvalue
        want.append(np.eye(9)[np.argmin(lm[perm])])
        q, _ = np.linalg.qr(rng.normal(size=(9, 9)))
        Ms.append(q @ np.diag(lm) @ q.T)
        want.append(q[:, 0])
    vec, ok = _run(prog, "eig", [np.array(Ms)], [((len(Ms), 9), np.float64), ((len(Ms),), np.int32)], 9)
    assert _sign_free_error(vec, np.array(want)).max() < 1e-9
    assert np.all(ok == 1)


def test_smallest_eigvec_flags_a_two_dimensional_null_space(prog):
    rng = np.random.default_rng(5)
    A = rng.normal(size=(50, 16, 9))
    A[:, :, 8] = A[:, :, 7] * 2.0  # two null directions
    A[:, :, 6] = A[:, :, 5] - A[:, :, 4]
    _, ok = _run(prog, "eig", [np.swapaxes(A, 1, 2) @ A], [((50, 9), np.float64), ((50,), np.int32)], 9)
    assert np.all(ok == 0)


def test_null_vector_8x9_equals_svd_and_flags_degenerate_systems(prog):
    rng = np.random.default_rng(7)
    A = rng.normal(size=(400, 8, 9)) * np.logspace(0, -2, 9)
    A[300:, 7] = A[300:, 6]  # repeated equation: rank 7
    A[350:, 7] = A[350:, 6] * (1 + 1e-9)  # below the 1e-6 singular-value ratio too
    vec, ok = _run(prog, "null8x9", [A], [((400, 9), np.float64), ((400,), np.int32)])
    _, s, vt = np.linalg.svd(A, full_matrices=True)
    degenerate = s[:, 7] <= R.DEGENERATE_SV_RATIO * np.sqrt((s**2).sum(axis=1))
    assert np.array_equal(ok == 0, degenerate) and degenerate[300:].all() and not degenerate[:300].any()
    err = _sign_free_error(vec[:300], vt[:300, 8])
    assert err.max() < 1e-10 * (s[:300, 0] / s[:300, 7]).max()
    assert np.abs(np.einsum("bij,bj->bi", A[:300], vec[:300])).max() < 1e-13


@pytest.mark.parametrize("planar,outliers", [(0.0, 0.3), (1.0, 0.2), (0.9, 0.5)])
def test_hypotheses_equal_reference_up_to_sign(prog, planar, outliers):
    x1, x2, _ = two_view_scene(500, planar=planar, outliers=outliers, noise_px=1.0, seed=3)
    p1n, T1 = R.normalize_points(x1)
    p2n, T2 = R.normalize_points(x2)
    sets = R.canonical_sets(sample_sets(500, 200, 9))
    H21, H12, vh = R.homography_hypotheses(p1n, p2n, T1, T2, sets)
    F21, vf = R.fundamental_hypotheses(p1n, p2n, T1, T2, sets)
    ab = np.concatenate([p1n[sets].reshape(200, 16), p2n[sets].reshape(200, 16)], axis=1)

    def par(T):
        return [-T[0, 2] / T[0, 0], -T[1, 2] / T[1, 1], T[0, 0], T[1, 1]]

    params = np.array(par(T1) + par(T2))
    models, ok = _run(prog, "hyp", [ab, params], [((200, 27), np.float64), ((400,), np.int32)])
    assert np.array_equal(ok[0::2] == 1, vh) and np.array_equal(ok[1::2] == 1, vf)
    for got, want, valid in ((models[:, :9], H21, vh), (models[:, 9:18], H12, vh), (models[:, 18:], F21, vf)):
        err = _sign_free_error(got[valid], want[valid].reshape(-1, 9))
        assert err.max() < 1e-8, err.max()


# The CPU lane kernels (kernels/ransac_lanes.cl): the same solver on double vector lanes, and the
# whole hypotheses_lanes kernel against the reference; built as the runner builds them, 8 lanes.
LANES = 8
LANE_HARNESS = r"""
__kernel void eig_lanes(__global const double *Ms, const int n, const int count, __global double *vecs, __global int *ok) {
    const int first = get_global_id(0) * HVW;
    HV M[81], v[9];
    for (int l = 0; l < HVW; l++)
        for (int i = 0; i < n * n; i++) V_LANE(M[i], l) = Ms[min(first + l, count - 1) * n * n + i];
    const HM o = smallest_eigvec_checked_v(M, n, v, 1);
    for (int l = 0; l < HVW && first + l < count; l++) {
        ok[first + l] = M_LANE(o, l) != 0;
        for (int i = 0; i < n; i++) vecs[(first + l) * n + i] = V_LANE(v[i], l);
    }
}
"""


@pytest.fixture(scope="module")
def lanes_prog():
    from hetslam.accel.kernel_sources import opencl_program_source

    ctx = cl.Context([DEV])
    src = opencl_program_source(fpga=False, with_ransac=True, constant_points=False, score_real="double",
                                score_vector=8, score_vectors=32, select_wg=256, hyp_lanes=LANES) + LANE_HARNESS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ctx, cl.CommandQueue(ctx), cl.Program(ctx, src).build()


def _eig_lanes(lanes_prog, Ms):
    ctx, q, p = lanes_prog
    count, n = Ms.shape[0], Ms.shape[1]
    mf = cl.mem_flags
    b_in = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(Ms, dtype=np.float64))
    vec, ok = np.empty((count, n)), np.empty(count, np.int32)
    b_vec, b_ok = cl.Buffer(ctx, mf.WRITE_ONLY, vec.nbytes), cl.Buffer(ctx, mf.WRITE_ONLY, ok.nbytes)
    cl.Kernel(p, "eig_lanes")(q, (-(-count // LANES),), None, b_in, np.int32(n), np.int32(count), b_vec, b_ok)
    cl.enqueue_copy(q, vec, b_vec)
    cl.enqueue_copy(q, ok, b_ok)
    return vec, ok


@pytest.mark.parametrize("n", [3, 9])
@pytest.mark.parametrize("grading", [0.0, 3.0, 6.0])
def test_lane_solver_equals_the_scalar_one_and_the_svd(prog, lanes_prog, n, grading):
    rng = np.random.default_rng(n * 10 + int(grading))
    A = rng.normal(size=(301, n + 7, n)) * np.logspace(0, -grading, n)  # 301: the last work-item part-full
    A[290:, :, -1] = A[290:, :, -2]  # and some two-dimensional null spaces among the lanes
    A[290:, :, -3] = 0.0
    M = np.swapaxes(A, 1, 2) @ A
    vec, ok = _eig_lanes(lanes_prog, M)
    want_vec, want_ok = _run(prog, "eig", [M], [((301, n), np.float64), ((301,), np.int32)], n)
    np.testing.assert_array_equal(ok, want_ok)
    assert np.all(ok[:290] == 1) and np.all(ok[290:] == 0)
    _, s, vt = np.linalg.svd(A[:290])
    gap = (s[:, -2] ** 2 - s[:, -1] ** 2) / s[:, 0] ** 2
    assert np.all(_sign_free_error(vec[:290], vt[:, -1]) * gap < 1e-12)
    assert _sign_free_error(vec[:290], want_vec[:290]).max() * gap.min() < 1e-12


def test_lane_solver_on_diagonal_and_clustered_spectra(lanes_prog):
    rng = np.random.default_rng(11)
    lam = np.array([[0.3, 1, 1, 1, 2, 2, 5, 5, 5], [1e-9, 4, 4, 4, 4, 4, 4, 4, 9], [2, 2.5, 3, 3, 3, 7, 7, 8, 8]])
    Ms, want = [], []
    for lm in lam:
        perm = rng.permutation(9)
        Ms.append(np.diag(lm[perm]))
        want.append(np.eye(9)[np.argmin(lm[perm])])
        q, _ = np.linalg.qr(rng.normal(size=(9, 9)))
        Ms.append(q @ np.diag(lm) @ q.T)
        want.append(q[:, 0])
    vec, ok = _eig_lanes(lanes_prog, np.array(Ms))
    assert _sign_free_error(vec, np.array(want)).max() < 1e-9
    assert np.all(ok == 1)


@pytest.mark.parametrize("planar,outliers,iterations", [(0.0, 0.3, 200), (1.0, 0.2, 13), (0.9, 0.5, 7)])
def test_hypotheses_lanes_equal_reference_up_to_sign(lanes_prog, planar, outliers, iterations):
    """The whole lane kernel (H by the DLT, F by the eigen-solve of the 8-point normal matrix, rank 2,
    the pixel-frame models and flags) against reference.py, iterations not a multiple of the lanes."""
    ctx, q, p = lanes_prog
    n = 500
    x1, x2, _ = two_view_scene(n, planar=planar, outliers=outliers, noise_px=1.0, seed=3)
    p1n, T1 = R.normalize_points(x1)
    p2n, T2 = R.normalize_points(x2)
    sets = R.canonical_sets(sample_sets(n, iterations, 9))
    sets[0] = sets[1]  # equal sets in one work-item: equal models
    sets[-1, 1] = sets[-1, 0] if iterations > 7 else sets[-1, 1]  # 7 distinct points: F degenerate (H not)
    H21, H12, vh = R.homography_hypotheses(p1n, p2n, T1, T2, sets)
    F21, vf = R.fundamental_hypotheses(p1n, p2n, T1, T2, sets)

    def par(T):
        return [-T[0, 2] / T[0, 0], -T[1, 2] / T[1, 1], T[0, 0], T[1, 1]]

    mf = cl.mem_flags
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a)) for a in
            (np.vstack([p1n, p2n]), np.array(par(T1) + par(T2)), sets.astype(np.int32))]  # fmt: skip
    md, ms, valid = np.empty((iterations, 27)), np.empty((iterations, 27)), np.empty(2 * iterations, np.int32)
    outs = [cl.Buffer(ctx, mf.WRITE_ONLY, a.nbytes) for a in (md, ms, valid)]
    cl.Kernel(p, "hypotheses_lanes")(q, (-(-iterations // LANES),), None, bufs[0], np.int32(n), bufs[1], bufs[2],
                                     np.int32(iterations), np.float64(1.0), *outs)  # fmt: skip
    for a, b in zip((md, ms, valid), outs):
        cl.enqueue_copy(q, a, b)
    assert np.array_equal(valid[0::2] == 1, vh) and np.array_equal(valid[1::2] == 1, vf)
    if iterations > 7:
        assert vh[-1] and not vf[-1]
    np.testing.assert_array_equal(md[0], md[1])
    for got, want, ok in ((md[:, :9], H21, vh), (md[:, 9:18], H12, vh), (md[:, 18:], F21, vf)):
        err = _sign_free_error(got[ok], want[ok].reshape(-1, 9))
        assert err.max() < 1e-8, err.max()
