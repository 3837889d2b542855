// Device math shared by the OpenCL (ransac.cl) and CUDA (ransac_hf.cu) kernels: the host prepends
// this file to both. It is written in the common subset of OpenCL C and CUDA C (plain doubles,
// private arrays, no vector types); HF_FN is defined by the host ("inline" / "__device__ inline").
//
// The null vector of the DLT (16x9) and 8-point (8x9) systems is the eigenvector of M = A^T A with
// the smallest eigenvalue: the last right singular vector ORB-SLAM2 takes from cv::SVDecomp. It is
// found from the tridiagonal form (Golub & Van Loan, ch. 8.3-8.4): Householder tridiagonalization,
// the smallest eigenvalue by Laguerre's method on the characteristic polynomial, the degeneracy
// rule by a Sturm count, then the one eigenvector needed by inverse iteration on the
// tridiagonal matrix, mapped back through the Householder reflectors. About 2.5 kflop per 9x9
// solve (implicit QR for all eigenvalues took 5 kflop, cyclic Jacobi with fixed sweeps 40 kflop).
// Everything here is double precision.
// ORB-SLAM2 would return an arbitrary vector of a >1-dimensional null space; we score it 0 instead:
// second-smallest singular value <= DEGENERATE_SV_RATIO * ||A||_F, the same rule as reference.py
// (||A||_F^2 is the trace of A^T A and of A A^T: exact and free, where s0 needed an eigen-solve).
#define DEGENERATE_SV_RATIO 1e-6
#define SINGULAR_DET 1e-12
#define EIG_EPS 2.220446049250313e-16
// |x|, max and sqrt inline: PoCL calls its fabs/fmax/sqrt builtins out of line, in the inner loops
// (__builtin_sqrt is clang's correctly rounded IEEE sqrt, the same value as sqrt).
#define HF_ABS(x) ((x) < 0.0 ? -(x) : (x))
#define HF_MAX(a, b) ((a) > (b) ? (a) : (b))
#if defined(__OPENCL_VERSION__) && defined(__clang__)
#define HF_SQRT(x) __builtin_sqrt(x)
#else
#define HF_SQRT(x) sqrt(x)
#endif
#define EIG_MAXN 9                  // the largest matrix solved here (9x9)
#define EIG_MAX_LAGUERRE 40         // Laguerre steps per eigenvalue; typically 3-6 (cubic convergence)

// Householder tridiagonalization of the symmetric n x n A (row-major, full storage), GvL alg. 8.3.1:
// Q^T A Q = T with Q = H_0 H_1 ... H_{n-3}. d = diag(T), e = sub-diagonal (n-1). The reflector
// vectors v_k are left in column k of A below the sub-diagonal row (A[i][k], i > k), beta_k in bet.
HF_FN void householder_tridiagonal(double *A, const int n, double *d, double *e, double *bet)
{
    double w[EIG_MAXN];
    for (int k = 0; k < n - 2; k++) {
        double sigma = 0.0;
        for (int i = k + 2; i < n; i++) sigma += A[i * n + k] * A[i * n + k];
        const double x0 = A[(k + 1) * n + k];
        double beta = 0.0, alpha = x0;
        if (sigma > 0.0) {
            const double mu = HF_SQRT(x0 * x0 + sigma);
            alpha = x0 <= 0.0 ? mu : -mu;  // H x = alpha e1, sign opposite to x0: no cancellation in v0
            const double v0 = x0 - alpha;
            beta = 2.0 / (v0 * v0 + sigma);
            A[(k + 1) * n + k] = v0;
        }
        bet[k] = beta;
        e[k] = alpha;
        if (beta == 0.0) continue;
        // A22 <- H A22 H = A22 - v w^T - w v^T, p = beta A22 v, w = p - (beta p^T v / 2) v
        double pv = 0.0;
        for (int i = k + 1; i < n; i++) {
            double s = 0.0;
            for (int j = k + 1; j < n; j++) s += A[i * n + j] * A[j * n + k];
            w[i] = beta * s;
            pv += w[i] * A[i * n + k];
        }
        const double c = 0.5 * beta * pv;
        for (int i = k + 1; i < n; i++) w[i] -= c * A[i * n + k];
        for (int i = k + 1; i < n; i++)
            for (int j = k + 1; j < n; j++) A[i * n + j] -= A[i * n + k] * w[j] + w[i] * A[j * n + k];
    }
    for (int i = 0; i < n; i++) d[i] = A[i * n + i];
    e[n - 2] = A[(n - 1) * n + (n - 2)];
}

// z <- Q z = H_0 (H_1 (... H_{n-3} z)): an eigenvector of T to one of A.
HF_FN void householder_apply(const double *A, const int n, const double *bet, double *z)
{
    for (int k = n - 3; k >= 0; k--) {
        double s = 0.0;
        for (int i = k + 1; i < n; i++) s += A[i * n + k] * z[i];
        s *= bet[k];
        for (int i = k + 1; i < n; i++) z[i] -= s * A[i * n + k];
    }
}

// The smallest or the largest eigenvalue of the symmetric tridiagonal (d, e) by Laguerre's method
// on p(x) = det(T - x I) (three-term recurrences for p, p', p''), from x beyond every eigenvalue
// (a Gershgorin bound): every root of p is real, so from there the iterates move monotonically to
// the nearest eigenvalue, cubically for a simple one (Wilkinson, The Algebraic Eigenvalue Problem,
// ch. 7). Stops when a step is below rtol |x| + atol, or changes direction (rounding noise at the
// root), or p(x) = 0. About 100 flop a step, no rotations: the implicit QR sweeps that found all n
// eigenvalues (a sqrt and a division per rotation) were over half of a 9x9 solve's time, and
// only the smallest one is needed (called from below the spectrum; from above it finds the largest).
HF_FN double tridiagonal_extreme_eigenvalue(const double *d, const double *e, const int n, double x,
                                            const double rtol, const double atol)
{
    double last = 0.0;
    for (int it = 0; it < EIG_MAX_LAGUERRE; it++) {
        double p0 = 1.0, p1 = d[0] - x, q0 = 0.0, q1 = -1.0, r0 = 0.0, r1 = 0.0;
        for (int k = 1; k < n; k++) {
            const double a = d[k] - x, b = e[k - 1] * e[k - 1];
            const double p2 = a * p1 - b * p0;
            const double q2 = a * q1 - p1 - b * q0;
            const double r2 = a * r1 - 2.0 * q1 - b * r0;
            p0 = p1; p1 = p2; q0 = q1; q1 = q2; r0 = r1; r1 = r2;
        }
        if (p1 == 0.0) break;  // x is an eigenvalue
        const double g = q1 / p1, h = g * g - r1 / p1;
        const double disc = HF_SQRT(HF_MAX((double)(n - 1) * ((double)n * h - g * g), 0.0));
        const double den = g < 0.0 ? g - disc : g + disc;  // the larger magnitude: towards the nearest root
        if (den == 0.0) break;
        const double step = (double)n / den;  // x_new = x - step
        if (it > 0 && step * last < 0.0) break;  // direction reversed: at the root to rounding
        x -= step;
        last = step;
        if (HF_ABS(step) <= rtol * HF_ABS(x) + atol) break;
    }
    return x;
}

// The number of eigenvalues of the symmetric tridiagonal (d, e) below x: the negative pivots of
// the LDL^T of T - x I (Sylvester's law of inertia; a zero pivot is nudged to -pivmin, LAPACK
// dlaneg's rule).
HF_FN int tridiagonal_count_below(const double *d, const double *e, const int n, const double x, const double pivmin)
{
    int count = 0;
    double q = d[0] - x;
    for (int k = 0;; k++) {
        if (HF_ABS(q) < pivmin) q = -pivmin;
        count += q < 0.0;
        if (k == n - 1) break;
        q = (d[k + 1] - x) - e[k] * e[k] / q;
    }
    return count;
}

// One eigenvector z of the tridiagonal (d, e) for the eigenvalue lambda: two steps of inverse
// iteration, (T - lambda I) z_new = z, by Gaussian elimination with partial pivoting (LAPACK
// dgtsv's scheme); an exactly zero pivot is replaced by eps ||T||, as inverse iteration allows.
HF_FN void tridiagonal_eigvec(const double *d, const double *e, const int n, const double lambda, double *z)
{
    double u0[EIG_MAXN], u1[EIG_MAXN], u2[EIG_MAXN], f[EIG_MAXN];
    int swp[EIG_MAXN];
    double tnorm = 0.0;
    for (int i = 0; i < n; i++) tnorm = HF_MAX(tnorm, HF_ABS(d[i]) + (i > 0 ? HF_ABS(e[i - 1]) : 0.0) + (i < n - 1 ? HF_ABS(e[i]) : 0.0));
    const double tiny = EIG_EPS * (tnorm > 0.0 ? tnorm : 1.0);
    for (int i = 0; i < n; i++) { u0[i] = d[i] - lambda; u1[i] = i < n - 1 ? e[i] : 0.0; u2[i] = 0.0; }
    for (int i = 0; i < n - 1; i++) {  // row i+1 holds (e[i], u0[i+1], u1[i+1]) at columns i, i+1, i+2
        const double sub = e[i];
        swp[i] = HF_ABS(sub) > HF_ABS(u0[i]);
        if (!swp[i]) {
            if (u0[i] == 0.0) u0[i] = tiny;
            f[i] = sub / u0[i];
            u0[i + 1] -= f[i] * u1[i];
        } else {
            f[i] = u0[i] / sub;
            u0[i] = sub;
            const double t = u0[i + 1];
            u0[i + 1] = u1[i] - f[i] * t;
            u1[i] = t;
            if (i < n - 2) {
                u2[i] = u1[i + 1];
                u1[i + 1] = -f[i] * u2[i];
            }
        }
    }
    if (u0[n - 1] == 0.0) u0[n - 1] = tiny;
    for (int i = 0; i < n; i++) z[i] = 1.0 + 0.25 * (double)i;  // any start not orthogonal to the eigenvector
    for (int pass = 0; pass < 2; pass++) {
        for (int i = 0; i < n - 1; i++) {
            if (swp[i]) { const double t = z[i]; z[i] = z[i + 1]; z[i + 1] = t; }
            z[i + 1] -= f[i] * z[i];
        }
        z[n - 1] /= u0[n - 1];
        z[n - 2] = (z[n - 2] - u1[n - 2] * z[n - 1]) / u0[n - 2];
        for (int i = n - 3; i >= 0; i--) z[i] = (z[i] - u1[i] * z[i + 1] - u2[i] * z[i + 2]) / u0[i];
        double m = 0.0;
        for (int i = 0; i < n; i++) m = HF_MAX(m, HF_ABS(z[i]));
        for (int i = 0; i < n; i++) z[i] /= m;
    }
}

// The unit eigenvector of the symmetric n x n M (destroyed) with the smallest eigenvalue, into out.
// With check (M = A^T A): returns 1 if the null space is one-dimensional (a usable hypothesis), 0
// if degenerate: the second-smallest eigenvalue <= DEGENERATE_SV_RATIO^2 * trace(M) (singular
// values squared; trace(M) = ||A||_F^2, the sum of T's diagonal). Without check (F's rank-2 step,
// which has no such rule) it returns 1 and skips the count.
HF_FN int smallest_eigvec_checked(double *M, const int n, double *out, const int check)
{
    double d[EIG_MAXN], e[EIG_MAXN], bet[EIG_MAXN];
    householder_tridiagonal(M, n, d, e, bet);
    double lo = d[0], tnorm = 0.0;  // Gershgorin: every eigenvalue is >= lo
    for (int i = 0; i < n; i++) {
        const double r = (i > 0 ? HF_ABS(e[i - 1]) : 0.0) + (i < n - 1 ? HF_ABS(e[i]) : 0.0);
        lo = d[i] - r < lo ? d[i] - r : lo;
        tnorm = HF_MAX(tnorm, HF_ABS(d[i]) + r);
    }
    const double lmin = tridiagonal_extreme_eigenvalue(d, e, n, lo, 4.0 * EIG_EPS, EIG_EPS * EIG_EPS * tnorm);
    int ok = 1;
    if (check) {
        double trace = 0.0;  // Q^T M Q = T keeps the trace
        for (int i = 0; i < n; i++) trace += d[i];
        // degenerate iff the second-smallest eigenvalue is <= ratio^2 trace: two eigenvalues below it
        const double tau = DEGENERATE_SV_RATIO * DEGENERATE_SV_RATIO * trace;
        ok = tridiagonal_count_below(d, e, n, tau, EIG_EPS * EIG_EPS * (tnorm > 0.0 ? tnorm : 1.0)) < 2 && trace > 0.0;
    }
    tridiagonal_eigvec(d, e, n, lmin, out);
    householder_apply(M, n, bet, out);
    double nrm = 0.0;
    for (int i = 0; i < n; i++) nrm += out[i] * out[i];
    nrm = 1.0 / HF_SQRT(nrm);
    for (int i = 0; i < n; i++) out[i] *= nrm;
    return ok;
}

HF_FN int smallest_eigvec(double *M, const int n, double *out) { return smallest_eigvec_checked(M, n, out, 1); }

HF_FN void matmul3(const double *A, const double *B, double *C)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            C[i * 3 + j] = A[i * 3] * B[j] + A[i * 3 + 1] * B[3 + j] + A[i * 3 + 2] * B[6 + j];
}

HF_FN double det3(const double *m)
{
    return m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) + m[2] * (m[3] * m[7] - m[4] * m[6]);
}

// T of eq. 5 from (mean x, mean y, sx, sy), its inverse, and its transpose
HF_FN void t_matrix(const double *p, double *T)
{
    T[0] = p[2]; T[1] = 0.0;  T[2] = -p[0] * p[2];
    T[3] = 0.0;  T[4] = p[3]; T[5] = -p[1] * p[3];
    T[6] = 0.0;  T[7] = 0.0;  T[8] = 1.0;
}
HF_FN void t_inverse(const double *p, double *T)
{
    T[0] = 1.0 / p[2]; T[1] = 0.0;        T[2] = p[0];
    T[3] = 0.0;        T[4] = 1.0 / p[3]; T[5] = p[1];
    T[6] = 0.0;        T[7] = 0.0;        T[8] = 1.0;
}
HF_FN void t_transpose(const double *p, double *T)
{
    T[0] = p[2];          T[1] = 0.0;           T[2] = 0.0;
    T[3] = 0.0;           T[4] = p[3];          T[5] = 0.0;
    T[6] = -p[0] * p[2];  T[7] = -p[1] * p[3];  T[8] = 1.0;
}

// Exactly 8 equations in 9 unknowns (the 8-point F): the null vector directly, by Gaussian
// elimination with complete pivoting (~500 flop) instead of an eigen-solve of A^T A. For a rank-8 A
// it is the SVD's last right singular vector up to sign, as backward-stable (error ~ eps s0 / s7).
// A (8x9, row-major) is overwritten; out gets the unit null vector.
HF_FN void null_vector_8x9(double *A, double *out)
{
    // columns are swapped in A itself (col remembers the order): every inner loop then indexes A
    // directly, where the indirection A[.. + col[j]] made each access a dependent load (the same
    // arithmetic in the same order, so bitwise the same result)
    int col[9];
    for (int j = 0; j < 9; j++) col[j] = j;
    for (int k = 0; k < 8; k++) {
        int pi = k, pj = k;
        double best = -1.0;
        for (int i = k; i < 8; i++)
            for (int j = k; j < 9; j++) {  // selects, not branches: the outcomes are data, unpredictable
                const double v = HF_ABS(A[9 * i + j]);
                const int take = v > best;
                pi = take ? i : pi;
                pj = take ? j : pj;
                best = take ? v : best;
            }
        for (int j = 0; j < 9; j++) { const double x = A[9 * k + j]; A[9 * k + j] = A[9 * pi + j]; A[9 * pi + j] = x; }
        for (int i = 0; i < 8; i++) { const double x = A[9 * i + k]; A[9 * i + k] = A[9 * i + pj]; A[9 * i + pj] = x; }
        const int t = col[k]; col[k] = col[pj]; col[pj] = t;
        const double piv = A[9 * k + k];
        const double ip = piv != 0.0 ? 1.0 / piv : 0.0;  // a zero pivot: A is 0 below row k
        for (int i = k + 1; i < 8; i++) {
            const double m = A[9 * i + k] * ip;
            for (int j = k; j < 9; j++) A[9 * i + j] -= m * A[9 * k + j];
        }
    }
    // U y = 0 with y[8] = 1 (y in the pivot order, x[col[j]] = y[j]): back-substitution
    double y[9];
    y[8] = 1.0;
    for (int k = 7; k >= 0; k--) {
        double s = 0.0;
        for (int j = k + 1; j < 9; j++) s += A[9 * k + j] * y[j];
        const double piv = A[9 * k + k];
        y[k] = piv != 0.0 ? -s / piv : 0.0;
    }
    double nrm = 0.0;
    for (int j = 0; j < 9; j++) nrm += y[j] * y[j];
    nrm = 1.0 / HF_SQRT(nrm);
    for (int j = 0; j < 9; j++) out[col[j]] = y[j] * nrm;
}

// The degeneracy rule of reference.py for an 8x9 A: usable iff s7 > DEGENERATE_SV_RATIO * ||A||_F.
// The s_i^2 are the eigenvalues of the 8x8 Gram matrix G = A A^T (trace ||A||_F^2), so s7^2 > tau =
// ratio^2 trace(G) iff G - tau I is positive definite (Sylvester's law of inertia): an LDL^T with
// all pivots > 0.
HF_FN int null_space_is_1d_8x9(const double *A)
{
    double G[64];
    for (int i = 0; i < 8; i++)
        for (int j = i; j < 8; j++) {
            double s = 0.0;
            for (int k = 0; k < 9; k++) s += A[9 * i + k] * A[9 * j + k];
            G[8 * i + j] = s;
            G[8 * j + i] = s;
        }
    double trace = 0.0;
    for (int i = 0; i < 8; i++) trace += G[9 * i];
    if (!(trace > 0.0)) return 0;  // A = 0
    const double tau = DEGENERATE_SV_RATIO * DEGENERATE_SV_RATIO * trace;
    for (int i = 0; i < 8; i++) G[9 * i] -= tau;
    for (int k = 0; k < 8; k++) {  // in-place LDL^T (no pivoting: fine for a definite matrix; fails otherwise)
        const double dk = G[9 * k];
        if (!(dk > 0.0)) return 0;
        for (int i = k + 1; i < 8; i++) {
            const double l = G[8 * i + k] / dk;
            for (int j = k + 1; j <= i; j++) G[8 * i + j] -= l * G[8 * j + k];
        }
    }
    return 1;
}

// The DLT's normal matrix M = A^T A (9x9, row-major) of 8 normalized point pairs a, b (u,v
// interleaved), for T = double or, in ransac_lanes.cl, a double vector (one hypothesis per lane).
// From its block structure instead of 16 rank-one updates (81 flop each): with p = (u1, v1, 1) the
// DLT rows are (0, -p, v2 p) and (p, 0, -u2 p), so M = [B 0 -Cu; 0 B -Cv; -Cu -Cv D] with
// B = sum p p^T, Cu = sum u2 p p^T, Cv = sum v2 p p^T, D = sum (u2^2 + v2^2) p p^T: 4 symmetric 3x3
// sums (~30 flop per point), packed (00, 01, 02, 11, 12, 22).
#define DLT_NORMAL_MATRIX(T, a, b, M)                                                                  \
    {                                                                                                  \
        T B_[6], Cu_[6], Cv_[6], D_[6];                                                                \
        for (int k = 0; k < 6; k++) { B_[k] = (T)0.0; Cu_[k] = (T)0.0; Cv_[k] = (T)0.0; D_[k] = (T)0.0; } \
        for (int i = 0; i < 8; i++) {                                                                  \
            const T u1 = (a)[2 * i], v1 = (a)[2 * i + 1], u2 = (b)[2 * i], v2 = (b)[2 * i + 1];        \
            const T w = u2 * u2 + v2 * v2;                                                             \
            const T pp[6] = {u1 * u1, u1 * v1, u1, v1 * v1, v1, (T)1.0};                               \
            for (int k = 0; k < 6; k++) {                                                              \
                B_[k] += pp[k];                                                                        \
                Cu_[k] += u2 * pp[k];                                                                  \
                Cv_[k] += v2 * pp[k];                                                                  \
                D_[k] += w * pp[k];                                                                    \
            }                                                                                          \
        }                                                                                              \
        for (int i = 0; i < 81; i++) (M)[i] = (T)0.0;                                                  \
        for (int i = 0; i < 3; i++)                                                                    \
            for (int j = 0; j < 3; j++) {                                                              \
                const int k = i <= j ? (i == 0 ? j : i + j + 1) : (j == 0 ? i : i + j + 1);            \
                (M)[9 * i + j] = B_[k];                                                                \
                (M)[9 * (3 + i) + 3 + j] = B_[k];                                                      \
                (M)[9 * (6 + i) + 6 + j] = D_[k];                                                      \
                (M)[9 * i + 6 + j] = -Cu_[k];                                                          \
                (M)[9 * (6 + i) + j] = -Cu_[k];                                                        \
                (M)[9 * (3 + i) + 6 + j] = -Cv_[k];                                                    \
                (M)[9 * (6 + i) + 3 + j] = -Cv_[k];                                                    \
            }                                                                                          \
    }

// Hn (the DLT's unit null vector, usable if ok) -> H21 = inv(T2) Hn T1, H12 = inv(H21); returns
// the validity (ok and Hn not singular). Also the last step of the CPU lane kernel (ransac_lanes.cl).
HF_FN int homography_from_null_vector(const double *h, int ok, const double *par1, const double *par2,
                                      double *H21, double *H12)
{
    double T[9], tmp[9];
    ok = ok && HF_ABS(det3(h)) > SINGULAR_DET;
    t_matrix(par1, T);
    matmul3(h, T, tmp);
    t_inverse(par2, T);
    matmul3(T, tmp, H21);
    const double d = det3(H21);
    const double id = ok ? 1.0 / d : 0.0;
    const double *m = H21;
    H12[0] = (m[4] * m[8] - m[5] * m[7]) * id;
    H12[1] = (m[2] * m[7] - m[1] * m[8]) * id;
    H12[2] = (m[1] * m[5] - m[2] * m[4]) * id;
    H12[3] = (m[5] * m[6] - m[3] * m[8]) * id;
    H12[4] = (m[0] * m[8] - m[2] * m[6]) * id;
    H12[5] = (m[2] * m[3] - m[0] * m[5]) * id;
    H12[6] = (m[3] * m[7] - m[4] * m[6]) * id;
    H12[7] = (m[1] * m[6] - m[0] * m[7]) * id;
    H12[8] = (m[0] * m[4] - m[1] * m[3]) * id;
    return ok;
}

// ComputeH21 (DLT, rows 2i and 2i+1 as in ORB-SLAM2) then H21 = inv(T2) Hn T1, H12 = inv(H21).
// a = 8 normalized points of frame 1 (u,v interleaved), b = of frame 2. Returns validity.
HF_FN int homography_hypothesis(const double *a, const double *b, const double *par1, const double *par2,
                                double *H21, double *H12)
{
    double M[81], h[9];
    DLT_NORMAL_MATRIX(double, a, b, M)
    const int ok = smallest_eigvec(M, 9, h);
    return homography_from_null_vector(h, ok, par1, par2, H21, H12);
}

// Fn (rank 2, normalized coordinates) -> F21 = T2^T Fn T1. Also used by ransac_lanes.cl.
HF_FN void fundamental_from_rank2(const double *f, const double *par1, const double *par2, double *F21)
{
    double T[9], tmp[9];
    t_matrix(par1, T);
    matmul3(f, T, tmp);
    t_transpose(par2, T);
    matmul3(T, tmp, F21);
}

// ComputeF21 (normalized 8-point), rank 2 by zeroing the smallest singular value:
// u diag(w1, w2, 0) vt = Fpre - (Fpre v3) v3^T with v3 the smallest eigenvector of Fpre^T Fpre.
// Then F21 = T2^T Fn T1. Returns validity.
HF_FN int fundamental_hypothesis(const double *a, const double *b, const double *par1, const double *par2,
                                 double *F21)
{
    double A[72], f[9], N[9], v3[3], fv[3];
    for (int i = 0; i < 8; i++) {
        const double u1 = a[2 * i], v1 = a[2 * i + 1], u2 = b[2 * i], v2 = b[2 * i + 1];
        double *r = A + 9 * i;
        r[0] = u2 * u1; r[1] = u2 * v1; r[2] = u2; r[3] = v2 * u1; r[4] = v2 * v1; r[5] = v2;
        r[6] = u1; r[7] = v1; r[8] = 1.0;
    }
    const int ok = null_space_is_1d_8x9(A);  // before null_vector_8x9, which overwrites A
    null_vector_8x9(A, f);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) N[i * 3 + j] = f[i] * f[j] + f[3 + i] * f[3 + j] + f[6 + i] * f[6 + j];
    smallest_eigvec_checked(N, 3, v3, 0);  // no degeneracy rule for the rank-2 step
    for (int i = 0; i < 3; i++) fv[i] = f[i * 3] * v3[0] + f[i * 3 + 1] * v3[1] + f[i * 3 + 2] * v3[2];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) f[i * 3 + j] -= fv[i] * v3[j];
    fundamental_from_rank2(f, par1, par2, F21);
    return ok;
}
