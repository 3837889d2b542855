// Device math shared by the OpenCL (ransac.cl) and CUDA (ransac_hf.cu) kernels: the host prepends
// this file to both. It is written in the common subset of OpenCL C and CUDA C (plain doubles,
// private arrays, no vector types); HF_FN is defined by the host ("inline" / "__device__ inline").
//
// The null vector of the DLT (16x9) and 8-point (8x9) systems is the eigenvector of A^T A with the
// smallest eigenvalue: the last right singular vector ORB-SLAM2 takes from cv::SVDecomp. It is
// found by cyclic Jacobi with a fixed sweep count (no data-dependent loop, so the OpenCL compiler
// can vectorize across work-items, one hypothesis each). Everything here is double precision.

#ifndef JACOBI_SWEEPS
#define JACOBI_SWEEPS 7
#endif
// ORB-SLAM2 would return an arbitrary vector of a >1-dimensional null space; we score it 0 instead.
// sqrt(lambda_second_smallest / lambda_max) <= DEGENERATE_SV_RATIO, the same rule as reference.py.
#define DEGENERATE_SV_RATIO 1e-6
#define SINGULAR_DET 1e-12

// Symmetric n x n M (row-major) -> eigenvalues on its diagonal, eigenvectors in the columns of V.
HF_FN void jacobi_eig(double *M, double *V, const int n)
{
    for (int i = 0; i < n * n; i++) V[i] = (i % (n + 1) == 0) ? 1.0 : 0.0;
    for (int sweep = 0; sweep < JACOBI_SWEEPS; sweep++) {
        for (int p = 0; p < n - 1; p++) {
            for (int q = p + 1; q < n; q++) {
                // symmetric Schur 2x2 (Golub & Van Loan, alg. 8.4.1), written branch-free
                const double apq = M[p * n + q];
                const int rotate = apq != 0.0;
                const double apq_safe = rotate ? apq : 1.0;
                const double tau = (M[q * n + q] - M[p * n + p]) / (2.0 * apq_safe);
                const double tt = (tau >= 0.0 ? 1.0 : -1.0) / (fabs(tau) + sqrt(1.0 + tau * tau));
                const double t = rotate ? tt : 0.0;
                const double c = 1.0 / sqrt(1.0 + t * t);
                const double s = t * c;
                for (int k = 0; k < n; k++) {  // M <- M J
                    const double mkp = M[k * n + p], mkq = M[k * n + q];
                    M[k * n + p] = c * mkp - s * mkq;
                    M[k * n + q] = s * mkp + c * mkq;
                }
                for (int k = 0; k < n; k++) {  // M <- J^T M
                    const double mpk = M[p * n + k], mqk = M[q * n + k];
                    M[p * n + k] = c * mpk - s * mqk;
                    M[q * n + k] = s * mpk + c * mqk;
                }
                for (int k = 0; k < n; k++) {  // V <- V J
                    const double vkp = V[k * n + p], vkq = V[k * n + q];
                    V[k * n + p] = c * vkp - s * vkq;
                    V[k * n + q] = s * vkp + c * vkq;
                }
            }
        }
    }
}

// After jacobi_eig on A^T A: the smallest eigenvector into out[n]; returns 1 if the null space is
// one-dimensional (a usable hypothesis), 0 if degenerate.
HF_FN int smallest_eigvec(const double *M, const double *V, const int n, double *out)
{
    int kmin = 0;
    double lmax = M[0];
    for (int k = 1; k < n; k++) {
        const double l = M[k * n + k];
        kmin = l < M[kmin * n + kmin] ? k : kmin;
        lmax = l > lmax ? l : lmax;
    }
    double second = 1e300;
    for (int k = 0; k < n; k++) {
        const double l = M[k * n + k];
        second = (k != kmin && l < second) ? l : second;
    }
    for (int k = 0; k < n; k++) out[k] = V[k * n + kmin];
    return second > DEGENERATE_SV_RATIO * DEGENERATE_SV_RATIO * lmax;
}

HF_FN void add_outer9(double *M, const double *r)
{
    for (int i = 0; i < 9; i++)
        for (int j = 0; j < 9; j++) M[i * 9 + j] += r[i] * r[j];
}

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

// ComputeH21 (DLT, rows 2i and 2i+1 as in ORB-SLAM2) then H21 = inv(T2) Hn T1, H12 = inv(H21).
// a = 8 normalized points of frame 1 (u,v interleaved), b = of frame 2. Returns validity.
HF_FN int homography_hypothesis(const double *a, const double *b, const double *par1, const double *par2,
                                double *H21, double *H12)
{
    double M[81], V[81], h[9], r[9], T[9], tmp[9];
    for (int i = 0; i < 81; i++) M[i] = 0.0;
    for (int i = 0; i < 8; i++) {
        const double u1 = a[2 * i], v1 = a[2 * i + 1], u2 = b[2 * i], v2 = b[2 * i + 1];
        r[0] = 0.0; r[1] = 0.0; r[2] = 0.0; r[3] = -u1; r[4] = -v1; r[5] = -1.0;
        r[6] = v2 * u1; r[7] = v2 * v1; r[8] = v2;
        add_outer9(M, r);
        r[0] = u1; r[1] = v1; r[2] = 1.0; r[3] = 0.0; r[4] = 0.0; r[5] = 0.0;
        r[6] = -u2 * u1; r[7] = -u2 * v1; r[8] = -u2;
        add_outer9(M, r);
    }
    jacobi_eig(M, V, 9);
    int ok = smallest_eigvec(M, V, 9, h);
    ok = ok && fabs(det3(h)) > SINGULAR_DET;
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

// ComputeF21 (normalized 8-point), rank 2 by zeroing the smallest singular value:
// u diag(w1, w2, 0) vt = Fpre - (Fpre v3) v3^T with v3 the smallest eigenvector of Fpre^T Fpre.
// Then F21 = T2^T Fn T1. Returns validity.
HF_FN int fundamental_hypothesis(const double *a, const double *b, const double *par1, const double *par2,
                                 double *F21)
{
    double M[81], V[81], f[9], r[9], T[9], tmp[9], N[9], W[9], v3[3], fv[3];
    for (int i = 0; i < 81; i++) M[i] = 0.0;
    for (int i = 0; i < 8; i++) {
        const double u1 = a[2 * i], v1 = a[2 * i + 1], u2 = b[2 * i], v2 = b[2 * i + 1];
        r[0] = u2 * u1; r[1] = u2 * v1; r[2] = u2; r[3] = v2 * u1; r[4] = v2 * v1; r[5] = v2;
        r[6] = u1; r[7] = v1; r[8] = 1.0;
        add_outer9(M, r);
    }
    jacobi_eig(M, V, 9);
    const int ok = smallest_eigvec(M, V, 9, f);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) N[i * 3 + j] = f[i] * f[j] + f[3 + i] * f[3 + j] + f[6 + i] * f[6 + j];
    jacobi_eig(N, W, 3);
    smallest_eigvec(N, W, 3, v3);
    for (int i = 0; i < 3; i++) fv[i] = f[i * 3] * v3[0] + f[i * 3 + 1] * v3[1] + f[i * 3 + 2] * v3[2];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) f[i * 3 + j] -= fv[i] * v3[j];
    t_matrix(par1, T);
    matmul3(f, T, tmp);
    t_transpose(par2, T);
    matmul3(T, tmp, F21);
    return ok;
}
