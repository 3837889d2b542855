// ransac_hf's hypotheses on CPUs: HVW iterations per work-item, one per lane of a double vector.
// PoCL runs hf_math.cl's solver one work-item at a time in scalar code (it does not vectorize a
// work-item loop that holds loops), so here the same algorithm runs on HV = double<HVW> lanes:
// every branch of hf_math.cl's solver is a select, every loop that stops early runs until all
// lanes have stopped, each lane keeping the value it stopped at. Needs hf_math.cl (for the scalar
// steps after the solve, per lane) and ransac.cl (store_homographies, store_fundamental) before it.
// Host-defined: HVW (2, 4, 8 or 16 lanes), HV (double<HVW>), HM (long<HVW>: what comparing two
// HV gives, -1 for true in each lane).
//
// H and F both come from the symmetric eigen-solve of the 9x9 normal matrix (H: hf_math.cl's
// blocks; F: A^T A of the 8x9 system), where the scalar kernel finds F's null vector by Gaussian
// elimination with complete pivoting: its pivot order differs per lane. The degeneracy rule is
// the same (second-smallest eigenvalue of A^T A, i.e. s7^2 for F, <= ratio^2 trace); F's null
// vector agrees with the elimination's to ~eps cond(A)^2 instead of ~eps cond(A) (both
// tested against numpy's SVD).

#define V_ABS(x) ((x) < (HV)0.0 ? -(x) : (x))
#define V_MAX(a, b) ((a) > (b) ? (a) : (b))
#define V_LANE(v, l) (((double *)&(v))[l])  // lane l of an HV in private memory
#define M_LANE(m, l) (((long *)&(m))[l])

// householder_tridiagonal of hf_math.cl, lane-wise. A lane with nothing to reflect (sigma = 0) gets
// beta = 0 and so an update by zeros, which leaves its (finite) A as the scalar code's skip does.
inline void householder_tridiagonal_v(HV *A, const int n, HV *d, HV *e, HV *bet)
{
    HV w[EIG_MAXN];
    for (int k = 0; k < n - 2; k++) {
        HV sigma = (HV)0.0;
        for (int i = k + 2; i < n; i++) sigma += A[i * n + k] * A[i * n + k];
        const HV x0 = A[(k + 1) * n + k];
        const HM reflect = sigma > (HV)0.0;
        const HV mu = sqrt(x0 * x0 + sigma);
        const HV alpha = reflect ? (x0 <= (HV)0.0 ? mu : -mu) : x0;
        const HV v0 = x0 - alpha;
        const HV beta = reflect ? (HV)2.0 / (v0 * v0 + sigma) : (HV)0.0;
        A[(k + 1) * n + k] = reflect ? v0 : x0;
        bet[k] = beta;
        e[k] = alpha;
        HV pv = (HV)0.0;
        for (int i = k + 1; i < n; i++) {
            HV s = (HV)0.0;
            for (int j = k + 1; j < n; j++) s += A[i * n + j] * A[j * n + k];
            w[i] = beta * s;
            pv += w[i] * A[i * n + k];
        }
        const HV c = (HV)0.5 * beta * pv;
        for (int i = k + 1; i < n; i++) w[i] -= c * A[i * n + k];
        for (int i = k + 1; i < n; i++)
            for (int j = k + 1; j < n; j++) A[i * n + j] -= A[i * n + k] * w[j] + w[i] * A[j * n + k];
    }
    for (int i = 0; i < n; i++) d[i] = A[i * n + i];
    e[n - 2] = A[(n - 1) * n + (n - 2)];
}

inline void householder_apply_v(const HV *A, const int n, const HV *bet, HV *z)
{
    for (int k = n - 3; k >= 0; k--) {
        HV s = (HV)0.0;
        for (int i = k + 1; i < n; i++) s += A[i * n + k] * z[i];
        s *= bet[k];
        for (int i = k + 1; i < n; i++) z[i] -= s * A[i * n + k];
    }
}

// tridiagonal_extreme_eigenvalue, lane-wise: a lane that meets one of the scalar code's stopping
// rules keeps its x from then on; the loop ends when every lane has stopped.
inline HV tridiagonal_extreme_eigenvalue_v(const HV *d, const HV *e, const int n, HV x, const HV rtol, const HV atol)
{
    HV last = (HV)0.0;  // step * last < 0 never holds in the first step, as the scalar code's it > 0
    HM done = (HM)0;
    for (int it = 0; it < EIG_MAX_LAGUERRE; it++) {
        HV p0 = (HV)1.0, p1 = d[0] - x, q0 = (HV)0.0, q1 = (HV)-1.0, r0 = (HV)0.0, r1 = (HV)0.0;
        for (int k = 1; k < n; k++) {
            const HV a = d[k] - x, b = e[k - 1] * e[k - 1];
            const HV p2 = a * p1 - b * p0;
            const HV q2 = a * q1 - p1 - b * q0;
            const HV r2 = a * r1 - (HV)2.0 * q1 - b * r0;
            p0 = p1; p1 = p2; q0 = q1; q1 = q2; r0 = r1; r1 = r2;
        }
        done |= p1 == (HV)0.0;
        const HV g = q1 / p1, h = g * g - r1 / p1;
        const HV disc = sqrt(V_MAX((HV)(n - 1) * ((HV)n * h - g * g), (HV)0.0));
        const HV den = g < (HV)0.0 ? g - disc : g + disc;
        done |= den == (HV)0.0;
        const HV step = (HV)n / den;
        done |= step * last < (HV)0.0;
        x = done ? x : x - step;
        last = done ? last : step;
        done |= V_ABS(step) <= rtol * V_ABS(x) + atol;
        if (all(done)) break;
    }
    return x;
}

inline HM tridiagonal_count_below_v(const HV *d, const HV *e, const int n, const HV x, const HV pivmin)
{
    HM count = (HM)0;
    HV q = d[0] - x;
    for (int k = 0;; k++) {
        q = V_ABS(q) < pivmin ? -pivmin : q;
        count -= q < (HV)0.0;  // a true lane is -1
        if (k == n - 1) break;
        q = (d[k + 1] - x) - e[k] * e[k] / q;
    }
    return count;
}

// tridiagonal_eigvec, lane-wise: both sides of each row swap computed, the lane's side selected.
inline void tridiagonal_eigvec_v(const HV *d, const HV *e, const int n, const HV lambda, HV *z)
{
    HV u0[EIG_MAXN], u1[EIG_MAXN], u2[EIG_MAXN], f[EIG_MAXN];
    HM swp[EIG_MAXN];
    HV tnorm = (HV)0.0;
    for (int i = 0; i < n; i++) {
        HV r = V_ABS(d[i]);
        if (i > 0) r += V_ABS(e[i - 1]);
        if (i < n - 1) r += V_ABS(e[i]);
        tnorm = V_MAX(tnorm, r);
    }
    const HV tiny = (HV)EIG_EPS * (tnorm > (HV)0.0 ? tnorm : (HV)1.0);
    for (int i = 0; i < n; i++) { u0[i] = d[i] - lambda; u1[i] = i < n - 1 ? e[i] : (HV)0.0; u2[i] = (HV)0.0; }
    for (int i = 0; i < n - 1; i++) {
        const HV sub = e[i], t = u0[i + 1];
        const HM s = V_ABS(sub) > V_ABS(u0[i]);
        const HV a0 = u0[i] == (HV)0.0 ? tiny : u0[i];  // the pivot without the swap
        const HV fn = sub / a0, fs = u0[i] / sub;
        swp[i] = s;
        f[i] = s ? fs : fn;
        u0[i + 1] = s ? u1[i] - fs * t : t - fn * u1[i];
        u0[i] = s ? sub : a0;
        u1[i] = s ? t : u1[i];
        if (i < n - 2) {
            const HV next = u1[i + 1];
            u2[i] = s ? next : u2[i];
            u1[i + 1] = s ? -fs * next : next;
        }
    }
    u0[n - 1] = u0[n - 1] == (HV)0.0 ? tiny : u0[n - 1];
    for (int i = 0; i < n; i++) z[i] = (HV)(1.0 + 0.25 * (double)i);
    for (int pass = 0; pass < 2; pass++) {
        for (int i = 0; i < n - 1; i++) {
            const HV zi = swp[i] ? z[i + 1] : z[i], zj = swp[i] ? z[i] : z[i + 1];
            z[i] = zi;
            z[i + 1] = zj - f[i] * zi;
        }
        z[n - 1] /= u0[n - 1];
        z[n - 2] = (z[n - 2] - u1[n - 2] * z[n - 1]) / u0[n - 2];
        for (int i = n - 3; i >= 0; i--) z[i] = (z[i] - u1[i] * z[i + 1] - u2[i] * z[i + 2]) / u0[i];
        HV m = (HV)0.0;
        for (int i = 0; i < n; i++) m = V_MAX(m, V_ABS(z[i]));
        for (int i = 0; i < n; i++) z[i] /= m;
    }
}

// smallest_eigvec_checked of hf_math.cl, lane-wise; -1 in the lanes whose null space is 1-D.
inline HM smallest_eigvec_checked_v(HV *M, const int n, HV *out, const int check)
{
    HV d[EIG_MAXN], e[EIG_MAXN], bet[EIG_MAXN];
    householder_tridiagonal_v(M, n, d, e, bet);
    HV lo = d[0], tnorm = (HV)0.0;
    for (int i = 0; i < n; i++) {
        HV r = (HV)0.0;
        if (i > 0) r += V_ABS(e[i - 1]);
        if (i < n - 1) r += V_ABS(e[i]);
        lo = d[i] - r < lo ? d[i] - r : lo;
        tnorm = V_MAX(tnorm, V_ABS(d[i]) + r);
    }
    const HV lmin = tridiagonal_extreme_eigenvalue_v(d, e, n, lo, (HV)(4.0 * EIG_EPS), (HV)(EIG_EPS * EIG_EPS) * tnorm);
    HM ok = (HM)-1;
    if (check) {
        HV trace = (HV)0.0;
        for (int i = 0; i < n; i++) trace += d[i];
        const HV tau = (HV)(DEGENERATE_SV_RATIO * DEGENERATE_SV_RATIO) * trace;
        const HV pivmin = (HV)(EIG_EPS * EIG_EPS) * (tnorm > (HV)0.0 ? tnorm : (HV)1.0);
        ok = (tridiagonal_count_below_v(d, e, n, tau, pivmin) < (HM)2) & (trace > (HV)0.0);
    }
    tridiagonal_eigvec_v(d, e, n, lmin, out);
    householder_apply_v(M, n, bet, out);
    HV nrm = (HV)0.0;
    for (int i = 0; i < n; i++) nrm += out[i] * out[i];
    nrm = (HV)1.0 / sqrt(nrm);
    for (int i = 0; i < n; i++) out[i] *= nrm;
    return ok;
}

// A^T A of the 8-point system (rows (u2 u1, u2 v1, u2, v2 u1, v2 v1, v2, u1, v1, 1)), lane-wise.
inline void fundamental_normal_matrix_v(const HV *a, const HV *b, HV *M)
{
    for (int i = 0; i < 81; i++) M[i] = (HV)0.0;
    for (int p = 0; p < 8; p++) {
        const HV u1 = a[2 * p], v1 = a[2 * p + 1], u2 = b[2 * p], v2 = b[2 * p + 1];
        const HV r[9] = {u2 * u1, u2 * v1, u2, v2 * u1, v2 * v1, v2, u1, v1, (HV)1.0};
        for (int i = 0; i < 9; i++)
            for (int j = i; j < 9; j++) M[9 * i + j] += r[i] * r[j];
    }
    for (int i = 0; i < 9; i++)
        for (int j = 0; j < i; j++) M[9 * i + j] = M[9 * j + i];
}

// The same outputs as ransac.cl's hypotheses (models_d, models_s, valid), HVW iterations per
// work-item: global size ceil(iterations / HVW). Lanes past the last iteration repeat it and
// write nothing.
__kernel void hypotheses_lanes(__global const double *restrict pn, const int n, __global const double *restrict params,
                               __global const int *restrict sets, const int iterations, const double sigma,
                               __global double *restrict models_d, __global SREAL *restrict models_s,
                               __global int *restrict valid)
{
    const int first = get_global_id(0) * HVW;
    if (first >= iterations) return;
    HV a[16], b[16], M[81], h[9], f[9], N[9], v3[3];
    for (int l = 0; l < HVW; l++) {
        const int it = min(first + l, iterations - 1);
        for (int j = 0; j < 8; j++) {
            const int idx = sets[it * 8 + j];
            V_LANE(a[2 * j], l) = pn[2 * idx];
            V_LANE(a[2 * j + 1], l) = pn[2 * idx + 1];
            V_LANE(b[2 * j], l) = pn[2 * (n + idx)];
            V_LANE(b[2 * j + 1], l) = pn[2 * (n + idx) + 1];
        }
    }
    DLT_NORMAL_MATRIX(HV, a, b, M)
    const HM ok_h = smallest_eigvec_checked_v(M, 9, h, 1);
    fundamental_normal_matrix_v(a, b, M);
    const HM ok_f = smallest_eigvec_checked_v(M, 9, f, 1);
    // rank 2 as fundamental_hypothesis: f - (f v3) v3^T, v3 the smallest eigenvector of f^T f
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) N[i * 3 + j] = f[i] * f[j] + f[3 + i] * f[3 + j] + f[6 + i] * f[6 + j];
    smallest_eigvec_checked_v(N, 3, v3, 0);
    for (int i = 0; i < 3; i++) {
        const HV fv = f[i * 3] * v3[0] + f[i * 3 + 1] * v3[1] + f[i * 3 + 2] * v3[2];
        for (int j = 0; j < 3; j++) f[i * 3 + j] -= fv * v3[j];
    }
    double p1[4], p2[4];
    for (int k = 0; k < 4; k++) { p1[k] = params[k]; p2[k] = params[4 + k]; }
    for (int l = 0; l < HVW && first + l < iterations; l++) {
        const int it = first + l;
        double hs[9], fs[9], H21[9], H12[9], F21[9];
        for (int k = 0; k < 9; k++) { hs[k] = V_LANE(h[k], l); fs[k] = V_LANE(f[k], l); }
        valid[2 * it] = homography_from_null_vector(hs, M_LANE(ok_h, l) != 0, p1, p2, H21, H12);
        valid[2 * it + 1] = M_LANE(ok_f, l) != 0;
        fundamental_from_rank2(fs, p1, p2, F21);
        store_homographies(H21, H12, p1, p2, sigma, models_d + 27 * it, models_s + 27 * it);
        store_fundamental(F21, p1, p2, sigma, models_d + 27 * it, models_s + 27 * it);
    }
}
