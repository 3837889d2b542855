// ransac_hf on OpenCL: ORB-SLAM2's FindHomography + FindFundamental over the same sample sets.
// Needs hf_math.cl before it (the host concatenates) and the double normalize kernel.
//   1. hypotheses:  one work-item per iteration: DLT H21/H12 and 8-point F21 (double precision).
//   2. score_hf:    one work-group per iteration, fused CheckHomography + CheckFundamental over all
//                   matches, reduced in local memory to a score and an inlier count per model.
//   3. select_best: one work-group: the first strictly-greatest score of each model, on the device,
//                   then that model's inlier mask. Only scores, counts, the two best models and the
//                   masks go back to the host.
// SREAL (float or double, host-defined) is the precision of the per-match scoring arithmetic;
// scores are always accumulated in double. SWG / BWG are the work-group sizes of kernels 2 and 3.

#pragma OPENCL EXTENSION cl_khr_fp64 : enable

#define TH_H 5.991
#define TH_F 3.841
#define TH_F_SCORE 5.991

__kernel void hypotheses(__global const double *restrict pn, const int n, __global const double *restrict params,
                         __global const int *restrict sets, const int iterations,
                         __global double *restrict models, __global int *restrict valid)
{
    const int it = get_global_id(0);
    if (it >= iterations) return;
    double a[16], b[16], p1[4], p2[4], H21[9], H12[9], F21[9];
    for (int j = 0; j < 8; j++) {
        const int idx = sets[it * 8 + j];
        a[2 * j] = pn[2 * idx];
        a[2 * j + 1] = pn[2 * idx + 1];
        b[2 * j] = pn[2 * (n + idx)];
        b[2 * j + 1] = pn[2 * (n + idx) + 1];
    }
    for (int k = 0; k < 4; k++) { p1[k] = params[k]; p2[k] = params[4 + k]; }
    const int vh = homography_hypothesis(a, b, p1, p2, H21, H12);
    const int vf = fundamental_hypothesis(a, b, p1, p2, F21);
    __global double *m = models + 27 * it;
    for (int k = 0; k < 9; k++) { m[k] = H21[k]; m[9 + k] = H12[k]; m[18 + k] = F21[k]; }
    valid[2 * it] = vh;
    valid[2 * it + 1] = vf;
}

// chi2 of match (u1,v1) <-> (u2,v2) under each model; NaN/Inf compare false, i.e. outside.
#define H_CHI2(h, us, vs, ud, vd, inv_s2, out)                                 \
    {                                                                          \
        const SREAL w_ = (SREAL)1 / (h[6] * us + h[7] * vs + h[8]);             \
        const SREAL du_ = (h[0] * us + h[1] * vs + h[2]) * w_ - ud;             \
        const SREAL dv_ = (h[3] * us + h[4] * vs + h[5]) * w_ - vd;             \
        out = (du_ * du_ + dv_ * dv_) * inv_s2;                                \
    }
#define F_CHI2_2(f, u1, v1, u2, v2, inv_s2, out) /* x2 to l2 = F21 x1 */     \
    {                                                                          \
        const SREAL a_ = f[0] * u1 + f[1] * v1 + f[2];                         \
        const SREAL b_ = f[3] * u1 + f[4] * v1 + f[5];                         \
        const SREAL c_ = f[6] * u1 + f[7] * v1 + f[8];                         \
        const SREAL num_ = a_ * u2 + b_ * v2 + c_;                             \
        out = num_ * num_ / (a_ * a_ + b_ * b_) * inv_s2;                      \
    }
#define F_CHI2_1(f, u1, v1, u2, v2, inv_s2, out) /* x1 to l1 = x2' F21 */    \
    {                                                                          \
        const SREAL a_ = f[0] * u2 + f[3] * v2 + f[6];                         \
        const SREAL b_ = f[1] * u2 + f[4] * v2 + f[7];                         \
        const SREAL c_ = f[2] * u2 + f[5] * v2 + f[8];                         \
        const SREAL num_ = a_ * u1 + b_ * v1 + c_;                             \
        out = num_ * num_ / (a_ * a_ + b_ * b_) * inv_s2;                      \
    }

__kernel __attribute__((reqd_work_group_size(SWG, 1, 1)))
void score_hf(__global const SREAL *restrict x, const int n, __global const double *restrict models,
              __global const int *restrict valid, const double inv_sigma2, const int iterations,
              __global double *restrict out)
{
    __local double acc_sh[SWG], acc_sf[SWG];
    __local int acc_ch[SWG], acc_cf[SWG];
    const int it = get_group_id(0);
    const int lid = get_local_id(0);
    SREAL h21[9], h12[9], f21[9];
    __global const double *m = models + 27 * it;
    for (int k = 0; k < 9; k++) { h21[k] = (SREAL)m[k]; h12[k] = (SREAL)m[9 + k]; f21[k] = (SREAL)m[18 + k]; }
    const SREAL is2 = (SREAL)inv_sigma2;
    double sh = 0.0, sf = 0.0;
    int ch = 0, cf = 0;
    for (int j = lid; j < n; j += SWG) {
        const SREAL u1 = x[2 * j], v1 = x[2 * j + 1], u2 = x[2 * (n + j)], v2 = x[2 * (n + j) + 1];
        SREAL c1, c2, e1, e2;
        H_CHI2(h12, u2, v2, u1, v1, is2, c1)  // x2 into image 1
        H_CHI2(h21, u1, v1, u2, v2, is2, c2)  // x1 into image 2
        const int i1 = c1 <= (SREAL)TH_H, i2 = c2 <= (SREAL)TH_H;
        sh += (i1 ? (double)((SREAL)TH_H - c1) : 0.0) + (i2 ? (double)((SREAL)TH_H - c2) : 0.0);
        ch += i1 & i2;
        F_CHI2_2(f21, u1, v1, u2, v2, is2, e1)
        F_CHI2_1(f21, u1, v1, u2, v2, is2, e2)
        const int k1 = e1 <= (SREAL)TH_F, k2 = e2 <= (SREAL)TH_F;
        sf += (k1 ? (double)((SREAL)TH_F_SCORE - e1) : 0.0) + (k2 ? (double)((SREAL)TH_F_SCORE - e2) : 0.0);
        cf += k1 & k2;
    }
    acc_sh[lid] = sh; acc_sf[lid] = sf; acc_ch[lid] = ch; acc_cf[lid] = cf;
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int offset = SWG / 2; offset > 0; offset >>= 1) {
        if (lid < offset) {
            acc_sh[lid] += acc_sh[lid + offset];
            acc_sf[lid] += acc_sf[lid + offset];
            acc_ch[lid] += acc_ch[lid + offset];
            acc_cf[lid] += acc_cf[lid + offset];
        }
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    if (lid == 0) {  // out = [scores_h | scores_f | counts_h | counts_f] (counts exact as doubles)
        const int vh = valid[2 * it], vf = valid[2 * it + 1];
        out[it] = vh ? acc_sh[0] : 0.0;
        out[iterations + it] = vf ? acc_sf[0] : 0.0;
        out[2 * iterations + it] = vh ? (double)acc_ch[0] : 0.0;
        out[3 * iterations + it] = vf ? (double)acc_cf[0] : 0.0;
    }
}

__kernel __attribute__((reqd_work_group_size(BWG, 1, 1)))
void select_best(__global const SREAL *restrict x, const int n, __global const double *restrict models,
                 const double inv_sigma2, const int iterations, __global double *restrict out,
                 __global uchar *restrict masks)
{
    // out[4*it + 0..1] = best H / F iteration (-1: none above 0); out[4*it + 2 ..] = H21, H12, F21
    __local double best_s[BWG];
    __local int best_i[BWG];
    __local int chosen[2];
    const int lid = get_local_id(0);
    for (int model = 0; model < 2; model++) {
        double bs = 0.0;  // ORB-SLAM2 starts from score 0 and keeps strictly greater ones
        int bi = -1;
        for (int i = lid; i < iterations; i += BWG) {
            const double s = out[model * iterations + i];
            bi = s > bs ? i : bi;
            bs = s > bs ? s : bs;
        }
        best_s[lid] = bs;
        best_i[lid] = bi;
        barrier(CLK_LOCAL_MEM_FENCE);
        for (int offset = BWG / 2; offset > 0; offset >>= 1) {
            if (lid < offset) {
                const double so = best_s[lid + offset];
                const int io = best_i[lid + offset];
                const int take = so > best_s[lid] || (so == best_s[lid] && io >= 0 && (best_i[lid] < 0 || io < best_i[lid]));
                best_s[lid] = take ? so : best_s[lid];
                best_i[lid] = take ? io : best_i[lid];
            }
            barrier(CLK_LOCAL_MEM_FENCE);
        }
        if (lid == 0) chosen[model] = best_i[0];
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    const int bh = chosen[0], bf = chosen[1];
    SREAL h21[9], h12[9], f21[9];
    __global const double *mh = models + 27 * (bh < 0 ? 0 : bh);
    __global const double *mf = models + 27 * (bf < 0 ? 0 : bf);
    for (int k = 0; k < 9; k++) { h21[k] = (SREAL)mh[k]; h12[k] = (SREAL)mh[9 + k]; f21[k] = (SREAL)mf[18 + k]; }
    const SREAL is2 = (SREAL)inv_sigma2;
    for (int j = lid; j < n; j += BWG) {
        const SREAL u1 = x[2 * j], v1 = x[2 * j + 1], u2 = x[2 * (n + j)], v2 = x[2 * (n + j) + 1];
        SREAL c1, c2, e1, e2;
        H_CHI2(h12, u2, v2, u1, v1, is2, c1)
        H_CHI2(h21, u1, v1, u2, v2, is2, c2)
        F_CHI2_2(f21, u1, v1, u2, v2, is2, e1)
        F_CHI2_1(f21, u1, v1, u2, v2, is2, e2)
        masks[j] = bh >= 0 && c1 <= (SREAL)TH_H && c2 <= (SREAL)TH_H;
        masks[n + j] = bf >= 0 && e1 <= (SREAL)TH_F && e2 <= (SREAL)TH_F;
    }
    if (lid == 0) {
        __global double *o = out + 4 * iterations;
        o[0] = (double)bh;
        o[1] = (double)bf;
        for (int k = 0; k < 18; k++) o[2 + k] = mh[k];
        for (int k = 0; k < 9; k++) o[20 + k] = mf[18 + k];
    }
}
