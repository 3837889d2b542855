// ransac_hf on OpenCL: ORB-SLAM2's FindHomography + FindFundamental over the same sample sets.
// Needs hf_math.cl before it (the host concatenates) and the double normalize kernel.
//   1. hypotheses:   one work-item per (iteration, model): DLT H21/H12 or 8-point F21 (double);
//                    global size 2 * ceil(iterations / local size) * local size.
//   2. score_hf:     one work-item per (block of matches, block of iterations): CheckHomography and
//                    CheckFundamental fused, SVW matches at a time in explicit vectors (PoCL does
//                    not vectorize a work-item loop that holds loops, so the kernel does it itself),
//                    in SREAL (float by default): partial score, inlier count and the number of
//                    "active" terms (what the error bound needs) per hypothesis; F terms near 3.841
//                    are done in double.
//   3. select_best:  one work-group: sums the partials per hypothesis (double), bounds each SREAL
//                    score, re-scores in double the hypotheses that could be the best (and those
//                    whose bound is large against their score), picks the first strictly-greatest
//                    double score of each model, writes every iteration's score and count, the two
//                    best models and their inlier masks (double, from the re-scoring pass).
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
#define CAND_MAX 256  // hypotheses select_best re-scores from a list (more: a scan of all)
#define REL_RESCORE 0.02  // score_hf redoes in double a partial whose bound exceeds this fraction of it

#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#if SVW == 1
#define VREAL SREAL
#define SINTV int  // the type of a comparison of VREALs
#define SLANE int  // one lane of it
#define TRUE_COUNT(m) (m)  // a scalar comparison is 1 when true, a vector one is -1 in each lane
#define HSUM(v) ((double)(v))
#define ICOUNT(v) (v)
#define ANY_LANE(m) (m)
#else
#define VREAL CAT(SREAL, SVW)
#define SINTV CAT(SINT, SVW)
#define SLANE SINT
#define TRUE_COUNT(m) (-(m))
#define ICOUNT(v) ((int)HSUM(v))
#if SVW == 2
#define ANY_LANE(m) (((m).s0 | (m).s1) != 0)
#elif SVW == 4
#define ANY_LANE(m) ((((m).s0 | (m).s1) | ((m).s2 | (m).s3)) != 0)
#elif SVW == 8
#define ANY_LANE(m) ANY4_((m).lo | (m).hi)
#elif SVW == 16
#define ANY_LANE(m) ANY4_(((m).lo.lo | (m).lo.hi) | ((m).hi.lo | (m).hi.hi))
#endif
#define ANY4_(m) ((((m).s0 | (m).s1) | ((m).s2 | (m).s3)) != 0)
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

// M <- M / ||M||_F (double) into dstu, and rounded to SREAL into dst: chi2 is invariant to the
// scale of H and F. score_hf scores with dst; the double re-scoring in select_best uses dstu.
inline void store_unit(const double *M, __global SREAL *dst, __global double *dstu)
{
    double s = 0.0;
    for (int k = 0; k < 9; k++) s += M[k] * M[k];
    s = 1.0 / sqrt(s);
    for (int k = 0; k < 9; k++) {
        dstu[k] = M[k] * s;
        dst[k] = (SREAL)(M[k] * s);
    }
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

// models_d: per iteration H21, H12, F21 in pixels (27 doubles, what the job returns);
// models_s: the same three in scoring coordinates at unit norm, as SREAL, models_u the same in
// double (for the exact re-scoring); valid: (H, F) flags.
__kernel void hypotheses(__global const double *restrict pn, const int n, __global const double *restrict params,
                         __global const int *restrict sets, const int iterations, const double sigma,
                         __global double *restrict models_d, __global SREAL *restrict models_s,
                         __global double *restrict models_u, __global int *restrict valid)
{
    // work-groups alternate H, F, H, F, ... over blocks of iterations: alike neighbours within a
    // work-group (SIMT devices) and an even H/F mix for every CPU thread (H costs ~2x F)
    const int wg = get_group_id(0), lsz = get_local_size(0);
    const int model = wg & 1;
    const int it = (wg >> 1) * lsz + get_local_id(0);
    if (it >= iterations) return;
    double a[16], b[16], p1[4], p2[4], M1[9], M2[9], S[9];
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
    __global double *mu = models_u + 27 * it;
    if (model == 0) {
        const int vh = homography_hypothesis(a, b, p1, p2, M1, M2);
        for (int k = 0; k < 9; k++) { md[k] = M1[k]; md[9 + k] = M2[k]; }
        homography_to_scoring(M1, p1, p2, sigma, S);
        store_unit(S, ms, mu);
        homography_to_scoring(M2, p2, p1, sigma, S);
        store_unit(S, ms + 9, mu + 9);
        valid[2 * it] = vh;
    } else {
        const int vf = fundamental_hypothesis(a, b, p1, p2, M1);
        for (int k = 0; k < 9; k++) md[18 + k] = M1[k];
        fundamental_to_scoring(M1, p1, p2, sigma, S);
        store_unit(S, ms + 18, mu + 18);
        valid[2 * it + 1] = vf;
    }
}

// chi2 in scoring coordinates (see the top). NaN/Inf compare false below, i.e. outside, as in
// reference.py; NaN coordinates pad the last block of matches and so score nothing.
#define H_CHI2(T, m, us, vs, ud, vd, out)                                   \
    {                                                                           \
        const T w_ = (SREAL)1 / ((m)[6] * (us) + (m)[7] * (vs) + (m)[8]);       \
        const T du_ = ((m)[0] * (us) + (m)[1] * (vs) + (m)[2]) * w_ - (ud);     \
        const T dv_ = ((m)[3] * (us) + (m)[4] * (vs) + (m)[5]) * w_ - (vd);     \
        out = du_ * du_ + dv_ * dv_;                                            \
    }
// x2 to l2 = F x1 (e2) and x1 to l1 = F' x2 (e1): the numerator x2' F x1 is common to both
#define F_CHI2(T, f, u1, v1, u2, v2, e1, e2)                                   \
    {                                                                           \
        const T a2_ = (f)[0] * (u1) + (f)[1] * (v1) + (f)[2];               \
        const T b2_ = (f)[3] * (u1) + (f)[4] * (v1) + (f)[5];               \
        const T c2_ = (f)[6] * (u1) + (f)[7] * (v1) + (f)[8];               \
        const T num_ = a2_ * (u2) + b2_ * (v2) + c2_;                       \
        const T a1_ = (f)[0] * (u2) + (f)[3] * (v2) + (f)[6];               \
        const T b1_ = (f)[1] * (u2) + (f)[4] * (v2) + (f)[7];               \
        const T nn_ = num_ * num_;                                          \
        e2 = nn_ / (a2_ * a2_ + b2_ * b2_);                                     \
        e1 = nn_ / (a1_ * a1_ + b1_ * b1_);                                     \
    }

inline SREAL scoring_coord(const double x, const double mean, const double inv_sigma)
{
    return (SREAL)((x - mean) * inv_sigma);
}

// CheckFundamental's chi2 of match j in double: (image 1, image 2).
inline double2 fundamental_chi2_d(__global const double *restrict pts, const int n, const int j,
                                  __global const double *restrict params, const double inv_sigma,
                                  __global const double *restrict fu)
{
    double f[9];
    for (int k = 0; k < 9; k++) f[k] = fu[k];
    const double u1 = (pts[2 * j] - params[0]) * inv_sigma, v1 = (pts[2 * j + 1] - params[1]) * inv_sigma;
    const double u2 = (pts[2 * (n + j)] - params[4]) * inv_sigma, v2 = (pts[2 * (n + j) + 1] - params[5]) * inv_sigma;
    double e1, e2;
    F_CHI2(double, f, u1, v1, u2, v2, e1, e2)
    return (double2)(e1, e2);
}

// CheckFundamental's two terms of match j in double: (score, 1 if an inlier in both images).
inline double2 fundamental_terms_d(__global const double *restrict pts, const int n, const int j,
                                   __global const double *restrict params, const double inv_sigma,
                                   __global const double *restrict fu)
{
    const double2 e = fundamental_chi2_d(pts, n, j, params, inv_sigma, fu);
    return (double2)((e.x <= TH_F ? TH_F_SCORE - e.x : 0.0) + (e.y <= TH_F ? TH_F_SCORE - e.y : 0.0),
                     (double)(e.x <= TH_F && e.y <= TH_F));
}

// H21 and H12 terms of match j in double: (score, 1 if an inlier in both images).
inline double2 homography_terms_d(const double u1, const double v1, const double u2, const double v2,
                                  const double *h, const double *g)
{
    double c1, c2;
    H_CHI2(double, g, u2, v2, u1, v1, c1)
    H_CHI2(double, h, u1, v1, u2, v2, c2)
    return (double2)((c1 <= TH_H ? TH_H - c1 : 0.0) + (c2 <= TH_H ? TH_H - c2 : 0.0), (double)(c1 <= TH_H && c2 <= TH_H));
}

// global size (ceil(n / SCHUNK), ceil(iterations / hyp_per_item)); per (iteration, chunk) o:
// psc[2 o + model] = partial score, pcnt[4 o + ...] = (inliers H, active H terms, inliers F,
// active F terms). An active term is one whose computed chi2 is within th + delta (delta: the
// per-term error bound, th_h_act = TH_H + delta_h etc., from the host): only those can score, in
// SREAL or exactly (see select_best). CheckFundamental's score jumps by TH_F_SCORE - TH_F = 2.15 at
// its test threshold, so a term whose SREAL chi2 is within delta_f of TH_F (th_f_lo, th_f_act]
// could be classified differently from the exact one: such terms (~3 % of the vectors have one) are
// left out of the SREAL sums and recomputed in double after the vector loop, so F's partial score
// has no jump error and its inlier count is exact. H's term score max(TH_H - chi2, 0) is continuous (0 at the
// threshold), so a crossing there moves the score by at most delta_h: no fix-up needed.
__kernel void score_hf(__global const double *restrict pts, const int n, __global const double *restrict params,
                       const double inv_sigma, __global const SREAL *restrict models_s,
                       __global const double *restrict models_u, const int iterations, const int hyp_per_item,
                       const double th_h_act, const double th_f_act, const double th_f_lo, const double delta_h,
                       const double delta_f, __global float *restrict psc, __global int *restrict pcnt)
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
    const VREAL th_h = (VREAL)TH_H, th_f = (VREAL)TH_F, th_fs = (VREAL)TH_F_SCORE, zero = (VREAL)0;
    const VREAL th_ha = (VREAL)(SREAL)th_h_act, th_fa = (VREAL)(SREAL)th_f_act, th_fl = (VREAL)(SREAL)th_f_lo;
    const int last = min(first + hyp_per_item, iterations);
    for (int it = first; it < last; it++) {
        SREAL h[9], g[9], f[9];  // H21, H12, F21 in scoring coordinates
        for (int k = 0; k < 9; k++) { h[k] = models_s[27 * it + k]; g[k] = models_s[27 * it + 9 + k]; f[k] = models_s[27 * it + 18 + k]; }
        VREAL sh = (VREAL)0, sf = (VREAL)0;
        SINTV ch = 0, cf = 0, ah = 0, af = 0;
        SINTV nm[2 * SNV], any_near = 0;  // per vector, the F terms near TH_F (image 1, image 2)
        double sf_fix = 0.0;  // their exact scores
        int cf_fix = 0;
        for (int v = 0; v < SNV; v++) {
            const VREAL u1 = u1v[v], v1 = v1v[v], u2 = u2v[v], v2 = v2v[v];
            VREAL c1, c2, e1, e2;
            H_CHI2(VREAL, g, u2, v2, u1, v1, c1)  // x2 into image 1
            H_CHI2(VREAL, h, u1, v1, u2, v2, c2)  // x1 into image 2
            sh += (c1 <= th_h ? th_h - c1 : zero) + (c2 <= th_h ? th_h - c2 : zero);
            ch += TRUE_COUNT((c1 <= th_h) & (c2 <= th_h));
            ah += TRUE_COUNT(c1 <= th_ha) + TRUE_COUNT(c2 <= th_ha);
            F_CHI2(VREAL, f, u1, v1, u2, v2, e1, e2)
            const SINTV a1 = e1 <= th_fa, a2 = e2 <= th_fa;
            const SINTV n1 = a1 & (e1 > th_fl), n2 = a2 & (e2 > th_fl);  // near TH_F: done in double below
            sf += (((e1 <= th_f) & ~n1) ? th_fs - e1 : zero) + (((e2 <= th_f) & ~n2) ? th_fs - e2 : zero);
            cf += TRUE_COUNT((e1 <= th_f) & (e2 <= th_f) & ~(n1 | n2));
            af += TRUE_COUNT(a1) + TRUE_COUNT(a2);
            nm[2 * v] = n1;
            nm[2 * v + 1] = n2;
            any_near |= n1 | n2;
        }
        if (ANY_LANE(any_near)) {  // rare (a few % of the vectors): those terms in double, out of the hot loop
            for (int v = 0; v < SNV; v++) {
                if (!ANY_LANE(nm[2 * v] | nm[2 * v + 1])) continue;
                const SLANE *l1 = (const SLANE *)&nm[2 * v], *l2 = (const SLANE *)&nm[2 * v + 1];
                for (int l = 0; l < SVW; l++) {
                    if (!(l1[l] | l2[l])) continue;
                    const double2 e = fundamental_chi2_d(pts, n, chunk * SCHUNK + v * SVW + l, params, inv_sigma,
                                                         models_u + 27 * it + 18);
                    sf_fix += (l1[l] && e.x <= TH_F ? TH_F_SCORE - e.x : 0.0) + (l2[l] && e.y <= TH_F ? TH_F_SCORE - e.y : 0.0);
                    cf_fix += e.x <= TH_F && e.y <= TH_F;  // the other term is on the same side in SREAL
                }
            }
        }
        double ps_h = HSUM(sh), ps_f = HSUM(sf) + sf_fix;
        int c_h = ICOUNT(ch), a_h = ICOUNT(ah), c_f = ICOUNT(cf) + cf_fix, a_f = ICOUNT(af);
        // a "weak" partial (its bound delta * active terms above REL_RESCORE of itself: a few terms
        // barely inside the threshold) is redone in double, exactly (then no active terms count), so
        // every SREAL partial, and hence every SREAL score, is within REL_RESCORE of itself by the
        // bound (rare: ~4 of 3200 partials on the benchmark scene)
        const int redo_h = a_h > 0 && delta_h * a_h > REL_RESCORE * ps_h;
        const int redo_f = a_f > 0 && delta_f * a_f > REL_RESCORE * ps_f;
        if (redo_h || redo_f) {
            double h_d[9], g_d[9];
            for (int k = 0; k < 9; k++) { h_d[k] = models_u[27 * it + k]; g_d[k] = models_u[27 * it + 9 + k]; }
            double2 th = (double2)(0.0, 0.0), tf = (double2)(0.0, 0.0);
            for (int k = 0; k < SCHUNK && chunk * SCHUNK + k < n; k++) {
                const int j = chunk * SCHUNK + k;
                if (redo_h) {
                    const double u1 = (pts[2 * j] - m1x) * inv_sigma, v1 = (pts[2 * j + 1] - m1y) * inv_sigma;
                    const double u2 = (pts[2 * (n + j)] - m2x) * inv_sigma, v2 = (pts[2 * (n + j) + 1] - m2y) * inv_sigma;
                    th += homography_terms_d(u1, v1, u2, v2, h_d, g_d);
                }
                if (redo_f) tf += fundamental_terms_d(pts, n, j, params, inv_sigma, models_u + 27 * it + 18);
            }
            if (redo_h) { ps_h = th.x; c_h = (int)th.y; a_h = 0; }
            if (redo_f) { ps_f = tf.x; c_f = (int)tf.y; a_f = 0; }
        }
        const int o = it * nchunks + chunk;
        psc[2 * o] = (float)ps_h;
        psc[2 * o + 1] = (float)ps_f;
        pcnt[4 * o] = c_h;
        pcnt[4 * o + 1] = a_h;
        pcnt[4 * o + 2] = c_f;
        pcnt[4 * o + 3] = a_f;
    }
}


#define RV 8  // matches per double vector in select_best's re-scoring (8 RV BWG >= 8192 matches: 32 flag bits)
#define DVEC double8
#define LVEC long8
#define DSUM8(v) ((((v).s0 + (v).s1) + ((v).s2 + (v).s3)) + (((v).s4 + (v).s5) + ((v).s6 + (v).s7)))

// Scoring coordinates (double) of matches j0 .. j0 + RV - 1 into X = (u1, v1, u2, v2); NaN past n.
inline void load_block_d(__global const double *restrict pts, const int n, __global const double *restrict params,
                         const double inv_sigma, const int j0, DVEC *X)
{
    double *x = (double *)X;
    for (int l = 0; l < RV; l++) {
        const int j = j0 + l, in = j < n, jj = in ? j : 0;
        x[l] = in ? (pts[2 * jj] - params[0]) * inv_sigma : NAN;
        x[RV + l] = in ? (pts[2 * jj + 1] - params[1]) * inv_sigma : NAN;
        x[2 * RV + l] = in ? (pts[2 * (n + jj)] - params[4]) * inv_sigma : NAN;
        x[3 * RV + l] = in ? (pts[2 * (n + jj) + 1] - params[5]) * inv_sigma : NAN;
    }
}

// CheckHomography (model 0; m = H21, H12) or CheckFundamental (1; m = F21) of a block of matches in
// double: per-match score and inlier mask.
inline void terms_block_d(const int model, const double *m, const DVEC *X, DVEC *sc, LVEC *in)
{
    const DVEC z = (DVEC)0.0;
    if (model == 0) {
        DVEC c1, c2;
        H_CHI2(DVEC, m + 9, X[2], X[3], X[0], X[1], c1)
        H_CHI2(DVEC, m, X[0], X[1], X[2], X[3], c2)
        const DVEC th = (DVEC)TH_H;
        *sc = (c1 <= th ? th - c1 : z) + (c2 <= th ? th - c2 : z);
        *in = (c1 <= th) & (c2 <= th);
    } else {
        DVEC e1, e2;
        F_CHI2(DVEC, m, X[0], X[1], X[2], X[3], e1, e2)
        const DVEC th = (DVEC)TH_F, ths = (DVEC)TH_F_SCORE;
        *sc = (e1 <= th ? ths - e1 : z) + (e2 <= th ? ths - e2 : z);
        *in = (e1 <= th) & (e2 <= th);
    }
}

// Whether select_best re-scores a hypothesis in double: a candidate for the best (s + b >= lo, the
// best's lower bound, and > 0: ORB-SLAM2 keeps only positive scores). score_hf keeps every SREAL
// partial within REL_RESCORE of itself by the bound, so b <= (REL_RESCORE + acc_rel) s; the
// 2 REL_RESCORE test is a guard that does not fire then (measured over 394 generated jobs, 8 to
// 4096 matches: every positive score within 4.3e-4 relative of the exact one, |S~ - S| <= 4.4 % of B).
inline int rescored(const double s, const double b, const double lo)
{
    return (s + b >= lo && s + b > 0.0) || b > 2 * REL_RESCORE * s;
}


// out = [scores_h (it) | scores_f | counts_h | counts_f (exact as doubles) | best_h, best_f,
//        H21 (9), H12 (9), F21 (9)]: the layout reference.result_from_device reads; then, as bytes
// right after those 4 it + 29 doubles, masks = [inliers_h (n) | inliers_f (n)] (0/1); then, at the
// next multiple of 8 bytes, bounds = [bound_h (it) | bound_f (it)] (doubles). One copy reads it all.
//
// Exact selection from SREAL scores. For each hypothesis i, S~ (the sum of its SREAL partials) and
// its bound B_i = delta * (active terms) + acc_rel * S~ satisfy |S~ - S| <= B_i, S the exact score
// (the derivation is in opencl_runtime.score_bounds). With L = max_i (S~_i - B_i) (and 0: ORB-SLAM2
// starts from score 0), every i with S~_i + B_i < L has S_i < L <= S_b for the true best b, so only
// the candidates S~_i + B_i >= L (and > 0) can be b; b is among them. The candidates are re-scored
// in double (models_u, the same arithmetic as the double path) and the first strictly greatest
// double score wins: the same iteration as the double path whenever the bound holds. Hypotheses
// whose bound is large against their score are re-scored too (see rescored). Those get their double
// scores and counts in out; the rest keep their SREAL ones (within B_i). The masks
// of the two best models are computed in double. With SREAL = double the bounds are ~1e-6 and the
// only candidates are the maximum and exact ties.
__kernel __attribute__((reqd_work_group_size(BWG, 1, 1)))
void select_best(__global const float *restrict psc, __global const int *restrict pcnt, const int nchunks,
                 __global const int *restrict valid, const int iterations, __global const double *restrict models_d,
                 __global const double *restrict pts, const int n, __global const double *restrict params,
                 const double inv_sigma, __global const double *restrict models_u, const double delta_h,
                 const double delta_f, const double acc_rel, __global double *restrict out)
{
    __local double red[4][BWG], tot[4];
    const int lid = get_local_id(0);
    __global double *bnd = out + 4 * iterations + 29 + (2 * n + 7) / 8;
    double lo[2] = {0.0, 0.0};
    for (int i = lid; i < iterations; i += BWG) {
        for (int model = 0; model < 2; model++) {
            double s = 0.0;
            int c = 0, a = 0;
            for (int k = 0; k < nchunks; k++) {
                const int o = i * nchunks + k;
                s += (double)psc[2 * o + model];
                c += pcnt[4 * o + 2 * model];
                a += pcnt[4 * o + 2 * model + 1];
            }
            const int ok = valid[2 * i + model];
            s = ok ? s : 0.0;
            const double b = ok ? (model ? delta_f : delta_h) * (double)a + acc_rel * s : 0.0;
            out[model * iterations + i] = s;
            out[(2 + model) * iterations + i] = ok ? (double)c : 0.0;
            bnd[model * iterations + i] = b;
            lo[model] = s - b > lo[model] ? s - b : lo[model];
        }
    }
    red[0][lid] = lo[0];
    red[1][lid] = lo[1];
    barrier(CLK_LOCAL_MEM_FENCE | CLK_GLOBAL_MEM_FENCE);
    for (int offset = BWG / 2; offset > 0; offset >>= 1) {
        if (lid < offset)
            for (int r = 0; r < 2; r++) red[r][lid] = red[r][lid + offset] > red[r][lid] ? red[r][lid + offset] : red[r][lid];
        barrier(CLK_LOCAL_MEM_FENCE);
    }
    const double lo_h = red[0][0], lo_f = red[1][0];
    barrier(CLK_LOCAL_MEM_FENCE);
    // the candidates as a list (entry 2 i + model) in local memory; more than CAND_MAX of them
    // (a job whose scores are all within their bounds of each other) falls back to a scan of all
    // iterations, same result
    __local int cand[CAND_MAX];
    __local int ncand;
    if (lid == 0) ncand = 0;
    barrier(CLK_LOCAL_MEM_FENCE);
    for (int i = lid; i < iterations; i += BWG) {
        for (int model = 0; model < 2; model++) {
            if (rescored(out[model * iterations + i], bnd[model * iterations + i], model ? lo_f : lo_h)) {
                const int k = atomic_inc(&ncand);
                if (k < CAND_MAX) cand[k] = 2 * i + model;
            }
        }
    }
    barrier(CLK_LOCAL_MEM_FENCE);
    const int nc = ncand, scan = nc > CAND_MAX;
    double bs[2] = {0.0, 0.0};  // ORB-SLAM2 starts from score 0 and keeps strictly greater ones
    int bi[2] = {-1, -1};
    uint best_bits[2] = {0, 0};  // the best's inlier flags (double), kept from its re-scoring pass
    // two hypotheses per pass over the matches (the usual case is one H and one F candidate)
    for (int q = 0; q < (scan ? 2 * iterations : nc); q += scan ? 1 : 2) {  // uniform across the work-group
        const int e0 = scan ? q : cand[q];
        const int e1 = !scan && q + 1 < nc ? cand[q + 1] : -1;
        if (scan && !rescored(out[(e0 & 1) * iterations + (e0 >> 1)], bnd[(e0 & 1) * iterations + (e0 >> 1)],
                              (e0 & 1) ? lo_f : lo_h))
            continue;
        const int ns = e1 < 0 ? 1 : 2;
        double m[2][18];  // per slot: H21, H12 or F21 (unit norm, scoring coordinates, double)
        for (int t = 0; t < ns; t++) {
            const int e = t ? e1 : e0;
            __global const double *mu = models_u + 27 * (e >> 1) + ((e & 1) ? 18 : 0);
            for (int k = 0; k < 9; k++) { m[t][k] = mu[k]; m[t][9 + k] = (e & 1) ? 0.0 : mu[9 + k]; }
        }
        // this work-item's blocks of RV matches j = RV (lid + BWG r) + l, as double vectors (PoCL does
        // not vectorize this loop across work-items): score, count and inlier flag bits r RV + l
        double acc[4] = {0.0, 0.0, 0.0, 0.0};  // per slot: score, count
        uint bits[2] = {0, 0};
        for (int r = 0; RV * (lid + BWG * r) < n; r++) {
            DVEC X[4];
            load_block_d(pts, n, params, inv_sigma, RV * (lid + BWG * r), X);
            for (int t = 0; t < ns; t++) {
                DVEC sc;
                LVEC in;
                terms_block_d(((t ? e1 : e0) & 1), m[t], X, &sc, &in);
                acc[2 * t] += DSUM8(sc);
                LVEC mv[1];
                mv[0] = in;
                const long *ml = (const long *)mv;
                for (int l = 0; l < RV; l++) {
                    acc[2 * t + 1] += ml[l] != 0;
                    bits[t] |= (uint)(ml[l] != 0) << (r * RV + l);
                }
            }
        }
        for (int k = 0; k < 4; k++) red[k][lid] = acc[k];
        barrier(CLK_LOCAL_MEM_FENCE);
        if (lid == 0) {  // one work-item sums: 2 barriers where a tree takes 9 (each a pass over the work-group on CPUs)
            double t4[4] = {0.0, 0.0, 0.0, 0.0};
            for (int k = 0; k < BWG; k++)
                for (int r = 0; r < 4; r++) t4[r] += red[r][k];
            for (int r = 0; r < 4; r++) tot[r] = t4[r];
        }
        barrier(CLK_LOCAL_MEM_FENCE);
        for (int t = 0; t < ns; t++) {
            const int e = t ? e1 : e0, i = e >> 1, model = e & 1;
            const double sc = tot[2 * t], c = tot[2 * t + 1];
            if (lid == 0) { out[model * iterations + i] = sc; out[(2 + model) * iterations + i] = c; }
            // the first strictly greatest: list order is arbitrary, so ties go to the lower iteration
            const int take = sc > bs[model] || (sc == bs[model] && bi[model] >= 0 && i < bi[model]);
            bi[model] = take ? i : bi[model];
            bs[model] = take ? sc : bs[model];
            best_bits[model] = take ? bits[t] : best_bits[model];
        }
        barrier(CLK_LOCAL_MEM_FENCE);  // red and tot are reused by the next pass
    }
    const int bh = bi[0], bf = bi[1];
    if (lid == 0) {
        __global const double *mh = models_d + 27 * (bh < 0 ? 0 : bh);
        __global const double *mf = models_d + 27 * (bf < 0 ? 0 : bf);
        __global double *o = out + 4 * iterations;
        o[0] = (double)bh;
        o[1] = (double)bf;
        for (int k = 0; k < 18; k++) o[2 + k] = mh[k];
        for (int k = 0; k < 9; k++) o[20 + k] = mf[18 + k];
    }
    // the inlier masks of the two best models (double, from their re-scoring; 0 where no best)
    __global uchar *masks = (__global uchar *)(out + 4 * iterations + 29);
    for (int r = 0; RV * (lid + BWG * r) < n; r++) {
        for (int l = 0; l < RV; l++) {
            const int j = RV * (lid + BWG * r) + l;
            if (j < n) {
                masks[j] = (best_bits[0] >> (r * RV + l)) & 1u;
                masks[n + j] = (best_bits[1] >> (r * RV + l)) & 1u;
            }
        }
    }
}
