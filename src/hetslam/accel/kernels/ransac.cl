// ransac_hf on OpenCL: ORB-SLAM2's FindHomography + FindFundamental over the same sample sets.
// Needs hf_math.cl before it (the host concatenates) and the double normalize kernel.
//   1. hypotheses:   one work-item per (iteration, model): DLT H21/H12 or 8-point F21 (double);
//                    global size 2 * ceil(iterations / local size) * local size. On CPUs the
//                    runner uses ransac_lanes.cl's hypotheses_lanes instead (the same outputs,
//                    several iterations per work-item in vector lanes).
//   2. score_hf:     one work-item per (block of matches, block of iterations): CheckHomography and
//                    CheckFundamental fused, SVW matches at a time in explicit vectors (PoCL does
//                    not vectorize a work-item loop that holds loops, so the kernel does it itself);
//                    each work-item writes its partial score and inlier count per hypothesis.
//   3. select_best:  one work-group: sums the partials per hypothesis (double), writes every
//                    iteration's score and count, picks the first strictly-greatest score of each
//                    model on the device (local-memory reduction), writes the two best models and
//                    then the inlier masks of those two (each work-item a share of the matches).
// Only scores, counts, the two best models and the masks go back to the host, in one buffer.
//
// Scoring coordinates: x_s = (x - mean) / sigma per image (mean from the normalize kernel). It is a
// similarity of the pixel frame, so chi2 = squared pixel distance / sigma^2 becomes the plain
// squared distance in x_s, for transfer errors and point-to-line distances alike, and centring keeps
// float arithmetic accurate (|x_s| ~ 300, no offset of ~1000 px to cancel). Each model is mapped to
// that frame in double, scaled to unit Frobenius norm (chi2 does not depend on the scale) and
// rounded to SREAL. Host-defined: SREAL (float or double) and SINT (int or long, its
// comparison lanes), SVW (matches per vector: 1, 2, 4, 8, 16),
// SNV (vectors per work-item), BWG (work-group size of select_best).

#pragma OPENCL EXTENSION cl_khr_fp64 : enable

#define TH_H 5.991
#define TH_F 3.841
#define TH_F_SCORE 5.991
#define SCHUNK (SVW * SNV)  // matches per work-item in score_hf

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#if SVW == 1
#define VREAL SREAL
#define TRUE_COUNT(m) (m)  // a scalar comparison is 1 when true, a vector one is -1 in each lane
#define HSUM(v) ((double)(v))
#else
#define VREAL CAT(SREAL, SVW)
#define TRUE_COUNT(m) (-(m))
#if SVW == 2
#define HSUM(v) ((double)(v).s0 + (double)(v).s1)
#elif SVW == 4
#define HSUM(v) ((double)((v).s0 + (v).s1) + (double)((v).s2 + (v).s3))
#elif SVW == 8
#define HSUM(v) HSUM4_((v).lo + (v).hi)
#elif SVW == 16
#define HSUM(v) HSUM4_(((v).lo.lo + (v).lo.hi) + ((v).hi.lo + (v).hi.hi))
#endif
#define HSUM4_(v) ((double)((v).s0 + (v).s1) + (double)((v).s2 + (v).s3))
#endif

// M <- M / ||M||_F (double), then rounded into dst: chi2 is invariant to the scale of H and F.
inline void store_unit(const double *M, __global SREAL *dst)
{
    double s = 0.0;
    for (int k = 0; k < 9; k++) s += M[k] * M[k];
    s = 1.0 / sqrt(s);
    for (int k = 0; k < 9; k++) dst[k] = (SREAL)(M[k] * s);
}

// P maps pixels of one image to scoring coordinates: P = [1/sg 0 -mx/sg; 0 1/sg -my/sg; 0 0 1].
// Homography x_dst ~ M x_src in pixels -> P_dst M P_src^-1.
inline void homography_to_scoring(const double *M, const double *ps, const double *pd, const double sg, double *out)
{
    double t[9];  // M P_src^-1, P_src^-1 = [sg 0 mx; 0 sg my; 0 0 1]
    for (int i = 0; i < 3; i++) {
        t[3 * i] = M[3 * i] * sg;
        t[3 * i + 1] = M[3 * i + 1] * sg;
        t[3 * i + 2] = M[3 * i] * ps[0] + M[3 * i + 1] * ps[1] + M[3 * i + 2];
    }
    for (int j = 0; j < 3; j++) {  // P_dst t
        out[j] = (t[j] - pd[0] * t[6 + j]) / sg;
        out[3 + j] = (t[3 + j] - pd[1] * t[6 + j]) / sg;
        out[6 + j] = t[6 + j];
    }
}

// x2' F x1 = 0 in pixels -> x2s' (P2^-T F P1^-1) x1s = 0.
inline void fundamental_to_scoring(const double *F, const double *p1, const double *p2, const double sg, double *out)
{
    double t[9];  // F P1^-1
    for (int i = 0; i < 3; i++) {
        t[3 * i] = F[3 * i] * sg;
        t[3 * i + 1] = F[3 * i + 1] * sg;
        t[3 * i + 2] = F[3 * i] * p1[0] + F[3 * i + 1] * p1[1] + F[3 * i + 2];
    }
    for (int j = 0; j < 3; j++) {  // P2^-T t, P2^-T = [sg 0 0; 0 sg 0; mx my 1]
        out[j] = sg * t[j];
        out[3 + j] = sg * t[3 + j];
        out[6 + j] = p2[0] * t[j] + p2[1] * t[3 + j] + t[6 + j];
    }
}

// One iteration's models into models_d (md: H21, H12, F21 in pixels) and models_s (ms: the same in
// scoring coordinates at unit norm); the hypotheses kernels' common last step.
inline void store_homographies(const double *H21, const double *H12, const double *p1, const double *p2,
                               const double sigma, __global double *md, __global SREAL *ms)
{
    double S[9];
    for (int k = 0; k < 9; k++) { md[k] = H21[k]; md[9 + k] = H12[k]; }
    homography_to_scoring(H21, p1, p2, sigma, S);
    store_unit(S, ms);
    homography_to_scoring(H12, p2, p1, sigma, S);
    store_unit(S, ms + 9);
}

inline void store_fundamental(const double *F21, const double *p1, const double *p2, const double sigma,
                              __global double *md, __global SREAL *ms)
{
    double S[9];
    for (int k = 0; k < 9; k++) md[18 + k] = F21[k];
    fundamental_to_scoring(F21, p1, p2, sigma, S);
    store_unit(S, ms + 18);
}

// models_d: per iteration H21, H12, F21 in pixels (27 doubles, what the job returns);
// models_s: the same three in scoring coordinates at unit norm, as SREAL; valid: (H, F) flags.
__kernel void hypotheses(__global const double *restrict pn, const int n, __global const double *restrict params,
                         __global const int *restrict sets, const int iterations, const double sigma,
                         __global double *restrict models_d, __global SREAL *restrict models_s,
                         __global int *restrict valid)
{
    // work-groups alternate H, F, H, F, ... over blocks of iterations: alike neighbours within a
    // work-group (SIMT devices) and an even H/F mix for every CPU thread (H costs ~2x F)
    const int wg = get_group_id(0), lsz = get_local_size(0);
    const int model = wg & 1;
    const int it = (wg >> 1) * lsz + get_local_id(0);
    if (it >= iterations) return;
    double a[16], b[16], p1[4], p2[4], M1[9], M2[9];
    for (int j = 0; j < 8; j++) {
        const int idx = sets[it * 8 + j];
        a[2 * j] = pn[2 * idx];
        a[2 * j + 1] = pn[2 * idx + 1];
        b[2 * j] = pn[2 * (n + idx)];
        b[2 * j + 1] = pn[2 * (n + idx) + 1];
    }
    for (int k = 0; k < 4; k++) { p1[k] = params[k]; p2[k] = params[4 + k]; }
    __global double *md = models_d + 27 * it;
    __global SREAL *ms = models_s + 27 * it;
    if (model == 0) {
        valid[2 * it] = homography_hypothesis(a, b, p1, p2, M1, M2);
        store_homographies(M1, M2, p1, p2, sigma, md, ms);
    } else {
        valid[2 * it + 1] = fundamental_hypothesis(a, b, p1, p2, M1);
        store_fundamental(M1, p1, p2, sigma, md, ms);
    }
}

// The four chi2 of one match in scoring coordinates (see the top): c1 = x2 transferred into image 1
// by H12 (g), c2 = x1 into image 2 by H21 (h), e2 = x2 to the epipolar line l2 = F21 x1, e1 = x1 to
// l1 = F21' x2 (the numerator x2' F21 x1 is common to both). The transfers need 1/w1, 1/w2 (the
// projective depths), the point-line distances 1/d1, 1/d2 (squared line normals): one division
// r = 1/(w1 w2 d1 d2) gives each as r times the other three (on this CPU a double division costs as
// much as ~15 multiplications; score_hf -5 % in an A/B, same scores). NaN/Inf compare false below,
// i.e. outside, as in reference.py; NaN coordinates pad the last block of matches and so score
// nothing. Where the reference differs: a w or d of exactly 0 (x at the epipole, or mapped to
// infinity) makes r Inf and all four chi2 of that match and hypothesis NaN (outside), where the
// reference loses only the directions it divides by 0 in; and the product w1 w2 d1 d2 (~|x_s|^6
// with unit-norm models) overflows for |x_s| > ~1e50 (float: ~1e6), where r = 0 would pass a
// wrong value.
#define HF_CHI2(T, g, h, f, u1, v1, u2, v2, c1, c2, e1, e2)                     \
    {                                                                           \
        const T w1_ = (g)[6] * (u2) + (g)[7] * (v2) + (g)[8];                   \
        const T w2_ = (h)[6] * (u1) + (h)[7] * (v1) + (h)[8];                   \
        const T a2_ = (f)[0] * (u1) + (f)[1] * (v1) + (f)[2];                   \
        const T b2_ = (f)[3] * (u1) + (f)[4] * (v1) + (f)[5];                   \
        const T c2_ = (f)[6] * (u1) + (f)[7] * (v1) + (f)[8];                   \
        const T a1_ = (f)[0] * (u2) + (f)[3] * (v2) + (f)[6];                   \
        const T b1_ = (f)[1] * (u2) + (f)[4] * (v2) + (f)[7];                   \
        const T num_ = a2_ * (u2) + b2_ * (v2) + c2_;                           \
        const T d2_ = a2_ * a2_ + b2_ * b2_, d1_ = a1_ * a1_ + b1_ * b1_;       \
        const T ww_ = w1_ * w2_, dd_ = d1_ * d2_;                               \
        const T r_ = (SREAL)1 / (ww_ * dd_);                                    \
        const T rw_ = r_ * dd_, rd_ = r_ * ww_ * (num_ * num_);                 \
        const T i1_ = rw_ * w2_, i2_ = rw_ * w1_; /* 1/w1, 1/w2 */              \
        const T du1_ = ((g)[0] * (u2) + (g)[1] * (v2) + (g)[2]) * i1_ - (u1);   \
        const T dv1_ = ((g)[3] * (u2) + (g)[4] * (v2) + (g)[5]) * i1_ - (v1);   \
        const T du2_ = ((h)[0] * (u1) + (h)[1] * (v1) + (h)[2]) * i2_ - (u2);   \
        const T dv2_ = ((h)[3] * (u1) + (h)[4] * (v1) + (h)[5]) * i2_ - (v2);   \
        c1 = du1_ * du1_ + dv1_ * dv1_;                                         \
        c2 = du2_ * du2_ + dv2_ * dv2_;                                         \
        e2 = rd_ * d1_; /* num^2 / d2 */                                        \
        e1 = rd_ * d2_; /* num^2 / d1 */                                        \
    }

inline SREAL scoring_coord(const double x, const double mean, const double inv_sigma)
{
    return (SREAL)((x - mean) * inv_sigma);
}

// global size (ceil(n / SCHUNK), ceil(iterations / hyp_per_item)); psc[2 * (it * nchunks + chunk)
// + model] = partial score, pcnt[...] = partial inlier count.
__kernel void score_hf(__global const double *restrict pts, const int n, __global const double *restrict params,
                       const double inv_sigma, __global const SREAL *restrict models_s, const int iterations,
                       const int hyp_per_item, __global float *restrict psc, __global int *restrict pcnt)
{
    const int chunk = get_global_id(0), nchunks = get_global_size(0);
    const int first = get_global_id(1) * hyp_per_item;
    // VREAL arrays written element-wise: PoCL calls vloadn/select out of line, a plain vector load
    // and the ?: operator (element-wise on vectors) compile to single instructions
    VREAL u1v[SNV], v1v[SNV], u2v[SNV], v2v[SNV];
    SREAL *u1s = (SREAL *)u1v, *v1s = (SREAL *)v1v, *u2s = (SREAL *)u2v, *v2s = (SREAL *)v2v;
    const double m1x = params[0], m1y = params[1], m2x = params[4], m2y = params[5];
    for (int k = 0; k < SCHUNK; k++) {
        const int j = chunk * SCHUNK + k;
        const int in = j < n;
        const int jj = in ? j : 0;
        u1s[k] = in ? scoring_coord(pts[2 * jj], m1x, inv_sigma) : (SREAL)NAN;
        v1s[k] = in ? scoring_coord(pts[2 * jj + 1], m1y, inv_sigma) : (SREAL)NAN;
        u2s[k] = in ? scoring_coord(pts[2 * (n + jj)], m2x, inv_sigma) : (SREAL)NAN;
        v2s[k] = in ? scoring_coord(pts[2 * (n + jj) + 1], m2y, inv_sigma) : (SREAL)NAN;
    }
    const int last = min(first + hyp_per_item, iterations);
    for (int it = first; it < last; it++) {
        SREAL h[9], g[9], f[9];  // H21, H12, F21 in scoring coordinates
        for (int k = 0; k < 9; k++) { h[k] = models_s[27 * it + k]; g[k] = models_s[27 * it + 9 + k]; f[k] = models_s[27 * it + 18 + k]; }
        VREAL sh = (VREAL)0, sf = (VREAL)0;
        VREAL zero = (VREAL)0;
#if SVW == 1
        int ch = 0, cf = 0;
#else
        CAT(SINT, SVW) ch = 0, cf = 0;  // the lane type of a SREAL comparison: int (float) / long (double)
#endif
        for (int v = 0; v < SNV; v++) {
            const VREAL u1 = u1v[v], v1 = v1v[v], u2 = u2v[v], v2 = v2v[v];
            VREAL c1, c2, e1, e2;
            HF_CHI2(VREAL, g, h, f, u1, v1, u2, v2, c1, c2, e1, e2)
            const VREAL th_h = (VREAL)TH_H;
            sh += (c1 <= th_h ? th_h - c1 : zero) + (c2 <= th_h ? th_h - c2 : zero);
            ch += TRUE_COUNT((c1 <= th_h) & (c2 <= th_h));
            const VREAL th_f = (VREAL)TH_F, th_fs = (VREAL)TH_F_SCORE;
            sf += (e1 <= th_f ? th_fs - e1 : zero) + (e2 <= th_f ? th_fs - e2 : zero);
            cf += TRUE_COUNT((e1 <= th_f) & (e2 <= th_f));
        }
        const int o = 2 * (it * nchunks + chunk);
        psc[o] = (float)HSUM(sh);
        psc[o + 1] = (float)HSUM(sf);
#if SVW == 1
        pcnt[o] = ch;
        pcnt[o + 1] = cf;
#else
        pcnt[o] = (int)HSUM(ch);
        pcnt[o + 1] = (int)HSUM(cf);
#endif
    }
}

// out = [scores_h (it) | scores_f | counts_h | counts_f (exact as doubles) | best_h, best_f,
//        H21 (9), H12 (9), F21 (9)]: the layout reference.result_from_device reads; then, as bytes
// right after those 4 it + 29 doubles, masks = [inliers_h (n) | inliers_f (n)] (0/1), so the host
// reads the whole result back with one copy.
// select_best picks the best iterations and writes the masks in the same launch: after the
// reduction every work-item of the (single) work-group tests its share of the matches.
__kernel __attribute__((reqd_work_group_size(BWG, 1, 1)))
void select_best(__global const float *restrict psc, __global const int *restrict pcnt, const int nchunks,
                 __global const int *restrict valid, const int iterations, __global const double *restrict models_d,
                 __global const double *restrict pts, const int n, __global const double *restrict params,
                 const double inv_sigma, __global const SREAL *restrict models_s, __global double *restrict out)
{
    __local double best_s[2][BWG];
    __local int best_i[2][BWG];
    const int lid = get_local_id(0);
    double bs[2] = {0.0, 0.0};  // ORB-SLAM2 starts from score 0 and keeps strictly greater ones
    int bi[2] = {-1, -1};
    for (int i = lid; i < iterations; i += BWG) {
        for (int model = 0; model < 2; model++) {
            double s = 0.0;
            int c = 0;
            for (int k = 0; k < nchunks; k++) {
                s += (double)psc[2 * (i * nchunks + k) + model];
                c += pcnt[2 * (i * nchunks + k) + model];
            }
            const int ok = valid[2 * i + model];
            s = ok ? s : 0.0;
            out[model * iterations + i] = s;
            out[(2 + model) * iterations + i] = ok ? (double)c : 0.0;
            bi[model] = s > bs[model] ? i : bi[model];
            bs[model] = s > bs[model] ? s : bs[model];
        }
    }
    for (int model = 0; model < 2; model++) { best_s[model][lid] = bs[model]; best_i[model][lid] = bi[model]; }
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int offset = BWG / 2; offset > 0; offset >>= 1) {
        if (lid < offset) {
            for (int model = 0; model < 2; model++) {  // the first maximum: ties go to the lower iteration
                const double so = best_s[model][lid + offset], sm = best_s[model][lid];
                const int io = best_i[model][lid + offset], im = best_i[model][lid];
                const int take = so > sm || (so == sm && io >= 0 && (im < 0 || io < im));
                best_s[model][lid] = take ? so : sm;
                best_i[model][lid] = take ? io : im;
            }
        }
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    const int bh = best_i[0][0], bf = best_i[1][0];
    if (lid == 0) {
        __global const double *mh = models_d + 27 * (bh < 0 ? 0 : bh);
        __global const double *mf = models_d + 27 * (bf < 0 ? 0 : bf);
        __global double *o = out + 4 * iterations;
        o[0] = (double)bh;
        o[1] = (double)bf;
        for (int k = 0; k < 18; k++) o[2 + k] = mh[k];
        for (int k = 0; k < 9; k++) o[20 + k] = mf[18 + k];
    }
    // the inlier masks of the two best models, the same SREAL tests as score_hf
    __global uchar *masks = (__global uchar *)(out + 4 * iterations + 29);
    __global const SREAL *mh = models_s + 27 * (bh < 0 ? 0 : bh);
    __global const SREAL *mf = models_s + 27 * (bf < 0 ? 0 : bf) + 18;
    SREAL h[9], g[9], f[9];
    for (int k = 0; k < 9; k++) { h[k] = mh[k]; g[k] = mh[9 + k]; f[k] = mf[k]; }
    for (int j = lid; j < n; j += BWG) {
        const SREAL u1 = scoring_coord(pts[2 * j], params[0], inv_sigma);
        const SREAL v1 = scoring_coord(pts[2 * j + 1], params[1], inv_sigma);
        const SREAL u2 = scoring_coord(pts[2 * (n + j)], params[4], inv_sigma);
        const SREAL v2 = scoring_coord(pts[2 * (n + j) + 1], params[5], inv_sigma);
        SREAL c1, c2, e1, e2;
        HF_CHI2(SREAL, g, h, f, u1, v1, u2, v2, c1, c2, e1, e2)
        masks[j] = bh >= 0 && c1 <= (SREAL)TH_H && c2 <= (SREAL)TH_H;
        masks[n + j] = bf >= 0 && e1 <= (SREAL)TH_F && e2 <= (SREAL)TH_F;
    }
}
