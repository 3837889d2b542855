// CUDA kernels equivalent to normalize.cl + ransac.cl (same math: hf_math.cl is prepended by the
// host with HF_FN = "__device__ inline"). Host-defined: SREAL (scoring precision), SWG, BWG, NWG.
// The hypotheses are the OpenCL ones (the same hf_math.cl functions: tridiagonal-QR eigen-solve for
// the DLT H, Gaussian elimination for the 8-point F), one thread per iteration. Scoring computes
// the same chi2 and scores as the OpenCL score_hf, per hypothesis in pixels in SREAL (one block per
// iteration); the OpenCL kernel instead scores in explicit vectors in a centred frame for CPUs.
// Launch shapes: normalize one block per frame, score_hf one block per iteration, select_best one block.
// NOTE: written for CuPy's RawModule (NVRTC); it has not run on an NVIDIA GPU in this project's
// development (see docs/accelerators.md).

#define TH_H 5.991
#define TH_F 3.841
#define TH_F_SCORE 5.991

template <typename T>
__device__ inline void normalize_body(const T *kpts, int n1, int n2, T *out, T *params, T *lm, T *acc)
{
    // kpts interleaved (x, y); lm holds the frame (2n), acc 2*NWG: the paper's offset-halving sums
    const int frame = blockIdx.x, lid = threadIdx.x;
    const int first = frame == 0 ? 0 : n1;
    const int n = frame == 0 ? n1 : n2;
    for (int i = lid; i < n; i += NWG) { lm[2 * i] = kpts[2 * (first + i)]; lm[2 * i + 1] = kpts[2 * (first + i) + 1]; }
    __syncthreads();
    T sx = 0, sy = 0;
    for (int i = lid; i < n; i += NWG) { sx += lm[2 * i]; sy += lm[2 * i + 1]; }
    acc[2 * lid] = sx; acc[2 * lid + 1] = sy;
    __syncthreads();
    for (int off = NWG / 2; off > 0; off >>= 1) {
        if (lid < off) { acc[2 * lid] += acc[2 * (lid + off)]; acc[2 * lid + 1] += acc[2 * (lid + off) + 1]; }
        __syncthreads();
    }
    const T mx = acc[0] / (T)n, my = acc[1] / (T)n;  // eq. 1
    __syncthreads();
    T dx = 0, dy = 0;
    for (int i = lid; i < n; i += NWG) { dx += fabs(lm[2 * i] - mx); dy += fabs(lm[2 * i + 1] - my); }
    acc[2 * lid] = dx; acc[2 * lid + 1] = dy;
    __syncthreads();
    for (int off = NWG / 2; off > 0; off >>= 1) {
        if (lid < off) { acc[2 * lid] += acc[2 * (lid + off)]; acc[2 * lid + 1] += acc[2 * (lid + off) + 1]; }
        __syncthreads();
    }
    const T scx = (T)1 / (acc[0] / (T)n), scy = (T)1 / (acc[1] / (T)n);  // eq. 2 with ORB-SLAM2's 1/N, eq. 4
    for (int i = lid; i < n; i += NWG) {
        out[2 * (first + i)] = (lm[2 * i] - mx) * scx;  // eq. 3
        out[2 * (first + i) + 1] = (lm[2 * i + 1] - my) * scy;
    }
    if (lid == 0) { params[4 * frame] = mx; params[4 * frame + 1] = my; params[4 * frame + 2] = scx; params[4 * frame + 3] = scy; }
}

extern "C" __global__ void normalize_frames(const float *kpts, int n1, int n2, float *out, float *params)
{
    extern __shared__ float smem_f[];  // 2*max(n1,n2) + 2*NWG floats
    const int nmax = n1 > n2 ? n1 : n2;
    normalize_body<float>(kpts, n1, n2, out, params, smem_f, smem_f + 2 * nmax);
}

extern "C" __global__ void normalize_frames_d(const double *kpts, int n1, int n2, double *out, double *params)
{
    extern __shared__ double smem_d[];
    const int nmax = n1 > n2 ? n1 : n2;
    normalize_body<double>(kpts, n1, n2, out, params, smem_d, smem_d + 2 * nmax);
}

extern "C" __global__ void hypotheses(const double *pn, int n, const double *params, const int *sets, int iterations,
                                      double *models, int *valid)
{
    const int it = blockIdx.x * blockDim.x + threadIdx.x;
    if (it >= iterations) return;
    double a[16], b[16], p1[4], p2[4], H21[9], H12[9], F21[9];
    for (int j = 0; j < 8; j++) {
        const int idx = sets[it * 8 + j];
        a[2 * j] = pn[2 * idx]; a[2 * j + 1] = pn[2 * idx + 1];
        b[2 * j] = pn[2 * (n + idx)]; b[2 * j + 1] = pn[2 * (n + idx) + 1];
    }
    for (int k = 0; k < 4; k++) { p1[k] = params[k]; p2[k] = params[4 + k]; }
    const int vh = homography_hypothesis(a, b, p1, p2, H21, H12);
    const int vf = fundamental_hypothesis(a, b, p1, p2, F21);
    double *m = models + 27 * it;
    for (int k = 0; k < 9; k++) { m[k] = H21[k]; m[9 + k] = H12[k]; m[18 + k] = F21[k]; }
    valid[2 * it] = vh; valid[2 * it + 1] = vf;
}

__device__ inline SREAL h_chi2(const SREAL *h, SREAL us, SREAL vs, SREAL ud, SREAL vd, SREAL is2)
{
    const SREAL w = (SREAL)1 / (h[6] * us + h[7] * vs + h[8]);
    const SREAL du = (h[0] * us + h[1] * vs + h[2]) * w - ud;
    const SREAL dv = (h[3] * us + h[4] * vs + h[5]) * w - vd;
    return (du * du + dv * dv) * is2;
}
__device__ inline SREAL f_chi2_2(const SREAL *f, SREAL u1, SREAL v1, SREAL u2, SREAL v2, SREAL is2)
{
    const SREAL a = f[0] * u1 + f[1] * v1 + f[2], b = f[3] * u1 + f[4] * v1 + f[5], c = f[6] * u1 + f[7] * v1 + f[8];
    const SREAL num = a * u2 + b * v2 + c;
    return num * num / (a * a + b * b) * is2;
}
__device__ inline SREAL f_chi2_1(const SREAL *f, SREAL u1, SREAL v1, SREAL u2, SREAL v2, SREAL is2)
{
    const SREAL a = f[0] * u2 + f[3] * v2 + f[6], b = f[1] * u2 + f[4] * v2 + f[7], c = f[2] * u2 + f[5] * v2 + f[8];
    const SREAL num = a * u1 + b * v1 + c;
    return num * num / (a * a + b * b) * is2;
}

extern "C" __global__ void score_hf(const SREAL *x, int n, const double *models, const int *valid, double inv_sigma2,
                                    int iterations, double *out)
{
    __shared__ double acc_sh[SWG], acc_sf[SWG];
    __shared__ int acc_ch[SWG], acc_cf[SWG];
    const int it = blockIdx.x, lid = threadIdx.x;
    SREAL h21[9], h12[9], f21[9];
    const double *m = models + 27 * it;
    for (int k = 0; k < 9; k++) { h21[k] = (SREAL)m[k]; h12[k] = (SREAL)m[9 + k]; f21[k] = (SREAL)m[18 + k]; }
    const SREAL is2 = (SREAL)inv_sigma2;
    double sh = 0.0, sf = 0.0;
    int ch = 0, cf = 0;
    for (int j = lid; j < n; j += SWG) {
        const SREAL u1 = x[2 * j], v1 = x[2 * j + 1], u2 = x[2 * (n + j)], v2 = x[2 * (n + j) + 1];
        const SREAL c1 = h_chi2(h12, u2, v2, u1, v1, is2), c2 = h_chi2(h21, u1, v1, u2, v2, is2);
        const int i1 = c1 <= (SREAL)TH_H, i2 = c2 <= (SREAL)TH_H;
        sh += (i1 ? (double)((SREAL)TH_H - c1) : 0.0) + (i2 ? (double)((SREAL)TH_H - c2) : 0.0);
        ch += i1 & i2;
        const SREAL e1 = f_chi2_2(f21, u1, v1, u2, v2, is2), e2 = f_chi2_1(f21, u1, v1, u2, v2, is2);
        const int k1 = e1 <= (SREAL)TH_F, k2 = e2 <= (SREAL)TH_F;
        sf += (k1 ? (double)((SREAL)TH_F_SCORE - e1) : 0.0) + (k2 ? (double)((SREAL)TH_F_SCORE - e2) : 0.0);
        cf += k1 & k2;
    }
    acc_sh[lid] = sh; acc_sf[lid] = sf; acc_ch[lid] = ch; acc_cf[lid] = cf;
    __syncthreads();
    for (int off = SWG / 2; off > 0; off >>= 1) {
        if (lid < off) {
            acc_sh[lid] += acc_sh[lid + off]; acc_sf[lid] += acc_sf[lid + off];
            acc_ch[lid] += acc_ch[lid + off]; acc_cf[lid] += acc_cf[lid + off];
        }
        __syncthreads();
    }
    if (lid == 0) {
        const int vh = valid[2 * it], vf = valid[2 * it + 1];
        out[it] = vh ? acc_sh[0] : 0.0;
        out[iterations + it] = vf ? acc_sf[0] : 0.0;
        out[2 * iterations + it] = vh ? (double)acc_ch[0] : 0.0;
        out[3 * iterations + it] = vf ? (double)acc_cf[0] : 0.0;
    }
}

extern "C" __global__ void select_best(const SREAL *x, int n, const double *models, double inv_sigma2, int iterations,
                                       double *out, unsigned char *masks)
{
    __shared__ double best_s[BWG];
    __shared__ int best_i[BWG];
    __shared__ int chosen[2];
    const int lid = threadIdx.x;
    for (int model = 0; model < 2; model++) {
        double bs = 0.0;
        int bi = -1;
        for (int i = lid; i < iterations; i += BWG) {
            const double s = out[model * iterations + i];
            bi = s > bs ? i : bi;
            bs = s > bs ? s : bs;
        }
        best_s[lid] = bs; best_i[lid] = bi;
        __syncthreads();
        for (int off = BWG / 2; off > 0; off >>= 1) {
            if (lid < off) {
                const double so = best_s[lid + off];
                const int io = best_i[lid + off];
                const int take = so > best_s[lid] || (so == best_s[lid] && io >= 0 && (best_i[lid] < 0 || io < best_i[lid]));
                if (take) { best_s[lid] = so; best_i[lid] = io; }
            }
            __syncthreads();
        }
        if (lid == 0) chosen[model] = best_i[0];
        __syncthreads();
    }
    const int bh = chosen[0], bf = chosen[1];
    SREAL h21[9], h12[9], f21[9];
    const double *mh = models + 27 * (bh < 0 ? 0 : bh);
    const double *mf = models + 27 * (bf < 0 ? 0 : bf);
    for (int k = 0; k < 9; k++) { h21[k] = (SREAL)mh[k]; h12[k] = (SREAL)mh[9 + k]; f21[k] = (SREAL)mf[18 + k]; }
    const SREAL is2 = (SREAL)inv_sigma2;
    for (int j = lid; j < n; j += BWG) {
        const SREAL u1 = x[2 * j], v1 = x[2 * j + 1], u2 = x[2 * (n + j)], v2 = x[2 * (n + j) + 1];
        const SREAL c1 = h_chi2(h12, u2, v2, u1, v1, is2), c2 = h_chi2(h21, u1, v1, u2, v2, is2);
        const SREAL e1 = f_chi2_2(f21, u1, v1, u2, v2, is2), e2 = f_chi2_1(f21, u1, v1, u2, v2, is2);
        masks[j] = bh >= 0 && c1 <= (SREAL)TH_H && c2 <= (SREAL)TH_H;
        masks[n + j] = bf >= 0 && e1 <= (SREAL)TH_F && e2 <= (SREAL)TH_F;
    }
    if (lid == 0) {
        double *o = out + 4 * iterations;
        o[0] = (double)bh; o[1] = (double)bf;
        for (int k = 0; k < 18; k++) o[2 + k] = mh[k];
        for (int k = 0; k < 9; k++) o[20 + k] = mf[18 + k];
    }
}
