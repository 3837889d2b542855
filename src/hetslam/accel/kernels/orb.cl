// orb_extract: ORB-SLAM2's ORB extractor as hetslam.features implements it (the numpy/OpenCV
// reference), in five kernels over all pyramid levels at once (one launch each, a level table
// says where each level's data lies):
//   fast_scores   FAST-9 score of every detection-region pixel, 16 pixels per work-item
//   fast_strong   per ~30 px cell: FAST(iniThFAST) corners with non-max suppression over the region
//   fast_weak     per cell without a strong corner: FAST(minThFAST) on the cell's sub-image, the
//                 way features/fast_cells.py runs it (all weak sub-images side by side in a strip)
//   orb_blur      the 7x7 sigma-2 Gaussian cv2.ORB smooths each level with (float, FMA, as cv2)
//   orb_describe  per kept keypoint: intensity-centroid moments and angle, 256-bit rBRIEF
// The quadtree distribution between fast_weak and orb_describe runs on the host, or on PoCL CPU
// devices as the orb_quadtree kernel (orb_quadtree.cl, appended to this program).
//
// The FAST score is cv2's: the largest t for which the pixel is a corner at threshold t (an arc
// of 9 of the 16 circle pixels all brighter than centre + t, or all darker than centre - t), which
// does not depend on the threshold (docs/accelerators.md). Scores below MIN_TH are stored as 0,
// exactly what cv2's FAST(minThFAST) keeps in its non-max-suppression buffer; a FAST(iniThFAST)
// corner is a pixel with score >= INI_TH strictly above its 8 neighbours' stored scores (a
// neighbour below INI_TH cannot beat it, so the two thresholds share one score map).
//
// Host defines: MIN_TH, INI_TH, CELL_WG (work-items per cell work-group), LV_STRIDE and the
// LV_* field indices of the level table, the blur kernel BK0..BK3 (float literals of
// cv2.getGaussianKernel(7, 2)), HAVE_FP64 where the device has doubles.

#pragma OPENCL FP_CONTRACT OFF
// (the host prepends orb_math.cl, with ORB_FN inline, ORB_GLOBAL __global, ORB_CONST __constant)

// Scores (>= 0) of 16 consecutive pixels of one row (p points at the first), row stride `step`,
// in saturating uchar arithmetic: where an arc's min(centre - circle) is >= 1 every term is positive
// and sub_sat is exact; where it is <= 0 the score is below any threshold and 0 is stored anyway.
inline uchar16 fast_score16(uchar16 c, __global const uchar *p, int step)
{
    uchar16 d[16], nd[16];
    for (int k = 0; k < 16; k++) {
        uchar16 q = vload16(0, p + CIRCLE_Y[k] * step + CIRCLE_X[k]);
        d[k] = sub_sat(c, q);
        nd[k] = sub_sat(q, c);
    }
    uchar16 a, b;
    ARC9_MAX_MIN(uchar16, d, a)
    ARC9_MAX_MIN(uchar16, nd, b)
    return max(a, b);  // the score plus one
}

// Whether any of 16 pixels can be a FAST(t) corner: an arc of 9 of the 16 holds two neighbouring
// compass points (0-4, 4-8, 8-12 or 12-0), so at least one such pair must pass (as cv2's test).
inline int fast_candidates16(uchar16 c, __global const uchar *p, int step, uchar t)
{
    uchar16 n = vload16(0, p - 3 * step), e = vload16(0, p + 3), so = vload16(0, p + 3 * step), w = vload16(0, p - 3);
    uchar16 tt = (uchar16)t;
    char16 bn = sub_sat(c, n) > tt, be = sub_sat(c, e) > tt, bs = sub_sat(c, so) > tt, bw = sub_sat(c, w) > tt;
    char16 dn = sub_sat(n, c) > tt, de = sub_sat(e, c) > tt, ds = sub_sat(so, c) > tt, dw = sub_sat(w, c) > tt;
    char16 m = (bn & be) | (be & bs) | (bs & bw) | (bw & bn) | (dn & de) | (de & ds) | (ds & dw) | (dw & dn);
    return any(m);
}

#ifdef WIDE_SCORES
// PoCL on CPUs: the same computation on WIDE_SCORES (64) pixels at once in clang's vectors of 64
// bytes (AVX-512 registers), loaded and stored as four uchar16; sub_sat, min, max and any written
// out (OpenCL's builtins take only its own vector types). Bitwise the uchar16 kernel's results.
typedef uchar u8w __attribute__((ext_vector_type(64)));
typedef char i8w __attribute__((ext_vector_type(64)));
#define JOIN2(a, b) __builtin_shufflevector(a, b, 0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16,17,18,19,20,21,22,23,24,25,26,27,28,29,30,31)
#define JOIN4(a, b) __builtin_shufflevector(a, b, 0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16,17,18,19,20,21,22,23,24,25,26,27,28,29,30,31,32,33,34,35,36,37,38,39,40,41,42,43,44,45,46,47,48,49,50,51,52,53,54,55,56,57,58,59,60,61,62,63)
#define LOADW(p) JOIN4(JOIN2(vload16(0, p), vload16(1, p)), JOIN2(vload16(2, p), vload16(3, p)))
#define PART(v, j) __builtin_shufflevector(v, v, 16 * j + 0, 16 * j + 1, 16 * j + 2, 16 * j + 3, 16 * j + 4, \
    16 * j + 5, 16 * j + 6, 16 * j + 7, 16 * j + 8, 16 * j + 9, 16 * j + 10, 16 * j + 11, 16 * j + 12, 16 * j + 13, \
    16 * j + 14, 16 * j + 15)
#define STOREW(v, p) { vstore16(PART(v, 0), 0, p); vstore16(PART(v, 1), 1, p); vstore16(PART(v, 2), 2, p); vstore16(PART(v, 3), 3, p); }
#define SUBSAT_W(a, b) ((a) > (b) ? (a) - (b) : (u8w)0)
#define MIN_W(a, b) ((a) < (b) ? (a) : (b))
#define MAX_W(a, b) ((a) > (b) ? (a) : (b))
#define ANY_W(m) any(PART(m, 0) | PART(m, 1) | PART(m, 2) | PART(m, 3))
// (loops unrolled: rolled, clang kept d, m2, m4 in stack memory indexed (k + j) & 15 per step)
#define ARC9_MAX_MIN_W(d, out)                                                            \
    {                                                                                     \
        u8w m2[16], m4[16];                                                               \
        _Pragma("unroll") for (int k = 0; k < 16; k++) m2[k] = MIN_W(d[k], d[(k + 1) & 15]); \
        _Pragma("unroll") for (int k = 0; k < 16; k++) m4[k] = MIN_W(m2[k], m2[(k + 2) & 15]); \
        out = MIN_W(MIN_W(m4[0], m4[4]), d[8]);                                           \
        _Pragma("unroll") for (int k = 1; k < 16; k++) out = MAX_W(out, MIN_W(MIN_W(m4[k], m4[(k + 4) & 15]), d[(k + 8) & 15])); \
    }

inline int fast_candidates_w(u8w c, __global const uchar *p, int step, uchar t)
{
    u8w n = LOADW(p - 3 * step), e = LOADW(p + 3), so = LOADW(p + 3 * step), w = LOADW(p - 3);
    u8w tt = (u8w)t;
    i8w bn = SUBSAT_W(c, n) > tt, be = SUBSAT_W(c, e) > tt, bs = SUBSAT_W(c, so) > tt, bw = SUBSAT_W(c, w) > tt;
    i8w dn = SUBSAT_W(n, c) > tt, de = SUBSAT_W(e, c) > tt, ds = SUBSAT_W(so, c) > tt, dw = SUBSAT_W(w, c) > tt;
    i8w m = (bn & be) | (be & bs) | (bs & bw) | (bw & bn) | (dn & de) | (de & ds) | (ds & dw) | (dw & dn);
    return ANY_W(m);
}

inline u8w fast_score_w(u8w c, __global const uchar *p, int step)
{
    // the brighter arcs, then the darker ones with the circle loaded again (16 vectors live at a
    // time instead of 32: AVX-512 has 32 registers)
    u8w d[16], a, b;
    _Pragma("unroll") for (int k = 0; k < 16; k++) d[k] = SUBSAT_W(c, LOADW(p + CIRCLE_Y[k] * step + CIRCLE_X[k]));
    ARC9_MAX_MIN_W(d, a)  // orb_math.cl's ARC9_MAX_MIN with the selects of these vectors
    _Pragma("unroll") for (int k = 0; k < 16; k++) d[k] = SUBSAT_W(LOADW(p + CIRCLE_Y[k] * step + CIRCLE_X[k]), c);
    ARC9_MAX_MIN_W(d, b)
    return MAX_W(a, b);  // the score plus one
}

// As below, WIDE_SCORES pixels per work-item (chunks counted by LV_WIDE_BASE).
__kernel void fast_scores(__global const uchar *restrict img, __global const int *restrict lv, const int n_levels,
                          const int n_items, __global uchar *restrict smap, __global int *restrict strong,
                          const int n_cells, __global ulong *restrict keys)
{
    int id = get_global_id(0);
    if (id < n_cells) strong[id] = 0;
    if (id == 0) keys[0] = 0;  // the corner count of fast_strong and fast_weak
    if (id >= n_items) return;
    int l = level_of(lv, n_levels, LV_WIDE_BASE, id);
    int local_id = id - LV(l, LV_WIDE_BASE);
    int chunks = LV(l, LV_MAP_STRIDE) / WIDE_SCORES;
    int y = local_id / chunks, x0 = (local_id - y * chunks) * WIDE_SCORES;
    int rw = LV(l, LV_REG_W), rh = LV(l, LV_REG_H), W = LV(l, LV_W);
    __global uchar *out = smap + LV(l, LV_MAP_OFF) + y * LV(l, LV_MAP_STRIDE) + x0;
    u8w zero = (u8w)0;
    if (y < FAST_BORDER || y >= rh - FAST_BORDER) {
        STOREW(zero, out)
        return;
    }
    __global const uchar *p = img + LV(l, LV_IMG_OFF) + (y + REGION_OFF) * W + x0 + REGION_OFF;
    u8w c = LOADW(p);
    if (!fast_candidates_w(c, p, W, (uchar)MIN_TH)) {
        STOREW(zero, out)
        return;
    }
    u8w s1 = fast_score_w(c, p, W);
    // lanes inside [3, rw - 3) with a score >= MIN_TH (s1 = score + 1 > MIN_TH)
    int lo = clamp(FAST_BORDER - x0, 0, 64), hi = clamp(rw - FAST_BORDER - x0, 0, 64);
    u8w lane = (u8w)(0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16,17,18,19,20,21,22,23,24,25,26,27,28,29,30,31,32,33,34,35,36,37,38,39,40,41,42,43,44,45,46,47,48,49,50,51,52,53,54,55,56,57,58,59,60,61,62,63);
    i8w keep = (lane >= (u8w)(uchar)lo) & (lane < (u8w)(uchar)hi) & (s1 > (u8w)(uchar)MIN_TH);
    u8w s = keep ? s1 - (u8w)1 : zero;
    STOREW(s, out)
}
#else
// Score map of every level's detection region (region-sized, rows LV_MAP_STRIDE apart, a multiple
// of 16): the score where cv2's FAST would evaluate the pixel (3 px inside the region) and the
// score is >= MIN_TH, else 0. One work-item: 16 pixels of one row. It also clears the cells'
// strong flags and the corner count for fast_strong.
__kernel void fast_scores(__global const uchar *restrict img, __global const int *restrict lv, const int n_levels,
                          const int n_items, __global uchar *restrict smap, __global int *restrict strong,
                          const int n_cells, __global ulong *restrict keys)
{
    int id = get_global_id(0);
    if (id < n_cells) strong[id] = 0;
    if (id == 0) keys[0] = 0;  // the corner count of fast_strong and fast_weak
    if (id >= n_items) return;
    int l = level_of(lv, n_levels, LV_ITEM_BASE, id);
    int local_id = id - LV(l, LV_ITEM_BASE);
    int chunks = LV(l, LV_MAP_STRIDE) / 16;
    int y = local_id / chunks, x0 = (local_id - y * chunks) * 16;
    int rw = LV(l, LV_REG_W), rh = LV(l, LV_REG_H), W = LV(l, LV_W);
    __global uchar *out = smap + LV(l, LV_MAP_OFF) + y * LV(l, LV_MAP_STRIDE) + x0;
    if (y < FAST_BORDER || y >= rh - FAST_BORDER) {
        vstore16((uchar16)0, 0, out);
        return;
    }
    // the buffer has 64 bytes of slack after the last level, so a chunk past the row end may read on
    __global const uchar *p = img + LV(l, LV_IMG_OFF) + (y + REGION_OFF) * W + x0 + REGION_OFF;
    uchar16 c = vload16(0, p);
    if (!fast_candidates16(c, p, W, (uchar)MIN_TH)) {
        vstore16((uchar16)0, 0, out);
        return;
    }
    short16 s = convert_short16(fast_score16(c, p, W)) - (short16)1;
    short16 xs = (short16)(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15) + (short16)x0;
    short16 keep = (s >= (short16)MIN_TH) & (xs >= (short16)FAST_BORDER) & (xs < (short16)(rw - FAST_BORDER));
    vstore16(convert_uchar16(select((short16)0, s, keep)), 0, out);
}
#endif

// ---- corners per cell -------------------------------------------------------------------------
// Cell c of level l, (i, j) = its row and column: ORB-SLAM2's sub-image starts at (j w, i h) in
// region pixels, w = ceil(reg_w / n_cols) (likewise h), and is w + 6 by h + 6 px, clipped to the
// region; FAST fires 3 px inside it, so the cell owns region pixels [3 + j w, 3 + j w + valid_w - 6).
#define CELL_GEOMETRY                                                                \
    int c = get_global_id(0) / CELL_WG; /* not the group id: launches with an offset */ \
    int l = level_of(lv, n_levels, LV_CELL_BASE, c);                                 \
    int cl_ = c - LV(l, LV_CELL_BASE);                                               \
    int ncols = LV(l, LV_NCOLS);                                                     \
    int ci = cl_ / ncols, cj = cl_ - ci * ncols;                                     \
    int rw = LV(l, LV_REG_W), rh = LV(l, LV_REG_H);                                  \
    int wc = LV(l, LV_WCELL), hc = LV(l, LV_HCELL);                                  \
    int tx0 = cj * wc, ty0 = ci * hc;                                                \
    int tile_w = wc + CELL_OVERLAP, tile_h = hc + CELL_OVERLAP;                      \
    int valid_w = min(tile_w, rw - tx0), valid_h = min(tile_h, rh - ty0);            \
    int mstride = LV(l, LV_MAP_STRIDE);                                              \
    __global const uchar *sm = smap + LV(l, LV_MAP_OFF);

// keys[0] holds the corner count (its low int), the corners follow from keys[1]
inline void emit(__global ulong *keys, int cap, ulong key)
{
    int at = atomic_inc((__global volatile int *)keys);
    if (at < cap) keys[1 + at] = key;
}

// FAST(iniThFAST) with non-max suppression over the whole region, 16 pixels of a row at a time;
// each corner marks its cell strong (features/fast_cells.py: the cell whose sub-image FAST saw it
// in; every writer stores 1, so no atomics). One work-item: STRONG_CHUNKS consecutive 16-pixel
// chunks of the score map from chunk `first` on (its level and row found once, then stepped: most
// chunks hold no score >= INI_TH, and the search and divisions cost more than their test).
__kernel void fast_strong(__global const uchar *restrict smap, __global const int *restrict lv, const int n_levels,
                          const int first, const int n_items, __global ulong *keys, const int cap,
                          __global int *restrict strong)
{
    int c = first + get_global_id(0) * STRONG_CHUNKS;
    if (c >= n_items) return;
    int c_end = min(c + STRONG_CHUNKS, n_items);
    int l = level_of(lv, n_levels, LV_ITEM_BASE, c);
    int ms = LV(l, LV_MAP_STRIDE), rh = LV(l, LV_REG_H);
    int chunks = ms / 16;
    int local_id = c - LV(l, LV_ITEM_BASE);
    int y = local_id / chunks, x0 = (local_id - y * chunks) * 16;
    for (; c < c_end; c++) {
        if (y >= FAST_BORDER && y < rh - FAST_BORDER) {
            __global const uchar *q = smap + LV(l, LV_MAP_OFF) + y * ms + x0;
            uchar16 s = vload16(0, q);
            char16 m = s >= (uchar16)INI_TH;
            if (any(m)) {
                m &= (s > vload16(0, q - 1)) & (s > vload16(0, q + 1));
                m &= (s > vload16(0, q - ms - 1)) & (s > vload16(0, q - ms)) & (s > vload16(0, q - ms + 1));
                m &= (s > vload16(0, q + ms - 1)) & (s > vload16(0, q + ms)) & (s > vload16(0, q + ms + 1));
                if (any(m)) {
                    char mm[16];
                    uchar ss[16];
                    vstore16(m, 0, mm);
                    vstore16(s, 0, ss);
                    int wc = LV(l, LV_WCELL), hc = LV(l, LV_HCELL);
                    int base = LV(l, LV_CELL_BASE) + ((y - FAST_BORDER) / hc) * LV(l, LV_NCOLS);
                    for (int i = 0; i < 16; i++) {
                        if (!mm[i]) continue;
                        int x = x0 + i;
                        emit(keys, cap, corner_key(l, x, y, ss[i]));
                        strong[base + (x - FAST_BORDER) / wc] = 1;
                    }
                }
            }
        }
        x0 += 16;  // the next chunk: on in the row, the next row, or the next level's first
        if (x0 == ms) {
            x0 = 0;
            if (++y == rh && l + 1 < n_levels) {
                l++;
                y = 0;
                ms = LV(l, LV_MAP_STRIDE);
                rh = LV(l, LV_REG_H);
            }
        }
    }
}

// FAST(minThFAST) in every cell without a strong corner, with the reference's strip semantics
// (orb_math.cl: strip_of, weak_corner).
__kernel __attribute__((reqd_work_group_size(CELL_WG, 1, 1)))
void fast_weak(__global const uchar *restrict img, __global const uchar *restrict smap, __global const int *restrict lv,
               const int n_levels, __global ulong *keys, const int cap, __global const int *restrict strong)
{
    CELL_GEOMETRY
    if (strong[c]) return;  // the whole work-group leaves: no barrier below
    int first = LV(l, LV_CELL_BASE), last = first + ncols * LV(l, LV_NROWS) - 1;
    strip_t st = strip_of(strong, c, first, last, ncols, wc, hc, tx0, ty0, rw, rh);
    int W = LV(l, LV_W);
    __global const uchar *limg = img + LV(l, LV_IMG_OFF);
    // one work-item per row of the cell: 16 scores at a time, and weak_corner only where a score
    // reaches MIN_TH (most pixels of a weak cell do not: a row is a few vector loads)
    int lid = get_local_id(0);
    int x_end = valid_w - FAST_BORDER;
    for (int ly = FAST_BORDER + lid; ly < valid_h - FAST_BORDER; ly += CELL_WG) {
        int y = ty0 + ly;
        __global const uchar *row = sm + y * mstride + tx0;
        for (int lx0 = FAST_BORDER; lx0 < x_end; lx0 += 16) {
            // (a chunk past the row's end reads on into the map, masked below; the map has slack)
            char16 m = vload16(0, row + lx0) >= (uchar16)MIN_TH;
            if (!any(m)) continue;
            char mm[16];
            vstore16(m, 0, mm);
            for (int i = 0; i < 16 && lx0 + i < x_end; i++) {
                if (!mm[i]) continue;
                int lx = lx0 + i, x = tx0 + lx;
                int v = weak_corner(limg, W, rw, rh, &st, row + lx, mstride, lx, ly);
                if (v) emit(keys, cap, corner_key(l, x, y, v));
            }
        }
    }
}

// ---- smoothing --------------------------------------------------------------------------------
// cv2.ORB smooths each level with GaussianBlur(7x7, sigma 2, BORDER_REFLECT_101); the cv2 this was
// checked against runs it as a float separable filter: rows k0 p0 then fma over taps 1..6,
// columns k3 h0 then fma over the symmetric pairs, rounded half to even (tests compare bitwise).
inline float16 blur_row(__global const uchar *row, int x0, int W, int inner)
{
    float16 p[7];
    if (inner) {
        for (int t = 0; t < 7; t++) p[t] = convert_float16(vload16(0, row + x0 + t - 3));
    } else {
        for (int t = 0; t < 7; t++) {
            float v[16];
            for (int i = 0; i < 16; i++) v[i] = row[reflect101(min(x0 + i, W - 1) + t - 3, W)];
            p[t] = vload16(0, v);
        }
    }
    float16 s = (float16)BK0 * p[0];
    s = fma(p[1], (float16)BK1, s);
    s = fma(p[2], (float16)BK2, s);
    s = fma(p[3], (float16)BK3, s);
    s = fma(p[4], (float16)BK2, s);
    s = fma(p[5], (float16)BK1, s);
    s = fma(p[6], (float16)BK0, s);
    return s;
}

// One work-item: 16 columns by BLUR_ROWS rows, the row-filtered rows kept in a sliding window.
__kernel void orb_blur(__global const uchar *restrict img, __global const int *restrict lv, const int n_levels,
                       const int n_items, __global uchar *restrict out)
{
    int id = get_global_id(0);
    if (id >= n_items) return;
    int l = level_of(lv, n_levels, LV_BLUR_BASE, id);
    int W = LV(l, LV_W), H = LV(l, LV_H);
    int chunks = (W + 15) / 16;
    int k = id - LV(l, LV_BLUR_BASE);
    int yb = k / chunks, x0 = (k - yb * chunks) * 16;
    int y0 = yb * BLUR_ROWS, y1 = min(y0 + BLUR_ROWS, H);
    __global const uchar *src = img + LV(l, LV_IMG_OFF);
    __global uchar *dst = out + LV(l, LV_IMG_OFF) + x0;
    int inner = x0 >= 3 && x0 + 16 + 3 <= W;
    float16 h0, h1, h2, h3, h4, h5, h6;
    h1 = blur_row(src + reflect101(y0 - 3, H) * W, x0, W, inner);
    h2 = blur_row(src + reflect101(y0 - 2, H) * W, x0, W, inner);
    h3 = blur_row(src + reflect101(y0 - 1, H) * W, x0, W, inner);
    h4 = blur_row(src + reflect101(y0, H) * W, x0, W, inner);
    h5 = blur_row(src + reflect101(y0 + 1, H) * W, x0, W, inner);
    h6 = blur_row(src + reflect101(y0 + 2, H) * W, x0, W, inner);
    for (int y = y0; y < y1; y++) {
        h0 = h1; h1 = h2; h2 = h3; h3 = h4; h4 = h5; h5 = h6;
        h6 = blur_row(src + reflect101(y + 3, H) * W, x0, W, inner);
        float16 v = (float16)BK3 * h3;
        v = fma(h4 + h2, (float16)BK2, v);
        v = fma(h5 + h1, (float16)BK1, v);
        v = fma(h6 + h0, (float16)BK0, v);
        uchar16 o = convert_uchar16_sat_rte(v);
        if (x0 + 16 <= W) {
            vstore16(o, 0, dst + y * W);
        } else {
            uchar t[16];
            vstore16(o, 0, t);
            for (int i = 0; x0 + i < W; i++) dst[y * W + i] = t[i];
        }
    }
}

// ---- orientation and descriptor ---------------------------------------------------------------
// kp[i] = (level, x, y) in level-image pixels. Moments m10 = sum u I, m01 = sum v I over the
// radius-15 circle (features/orientation.py); the angle in degrees as the reference computes it
// (double atan2, then [0, 360)); the descriptor as cv2.ORB.compute: angle as float, times
// (float)(pi/180), cos and sin rounded to float, each pattern point rotated in float and rounded
// half to even, bit = blurred(a) < blurred(b).
// One work-item per keypoint, in explicit vectors (implicit vectorization across work-items of
// gathers and of the circle's uneven rows did not pay on PoCL): the moments row by row as two
// 16-lane vectors masked to the circle (wmask: per row |v| the 32 weights u where |u| <= umax[|v|],
// u = -15..16, 0 outside), then 16 pattern pairs at a time rotated in float16.
#ifdef ORB_GATHER512
// PoCL on an AVX-512 CPU: clang's target builtins (the device is this host's CPU, a flat address
// space); OpenCL's vectors and the builtins' GCC vectors meet through a union (a bitcast)
typedef int v16si_t __attribute__((__vector_size__(64)));
typedef union { int16 cl; v16si_t gcc; } v16_cast;
inline int16 gather16(__global const uchar *base, int16 idx)
{
    v16_cast i, z, r;
    i.cl = idx;
    z.cl = (int16)0;
    r.gcc = __builtin_ia32_gathersiv16si(z.gcc, (const void *)(ulong)base, i.gcc, (unsigned short)0xFFFF, 1);
    return r.cl & (int16)0xFF;
}
inline uint less16(int16 a, int16 b)
{
    v16_cast x, y;
    x.cl = a;
    y.cl = b;
    return (uint)__builtin_ia32_cmpd512_mask(x.gcc, y.gcc, 1, (unsigned short)0xFFFF);  // 1: signed <
}
#endif

__kernel void orb_describe(__global const uchar *restrict img, __global const uchar *restrict blurred,
                           __global const int *restrict lv, __global const int *restrict kp, const int n_kp,
                           __constant float *restrict pattern, __constant short *restrict wmask,
                           __global int *restrict out)
{
    int i = get_global_id(0);
    if (i >= n_kp) return;
    int l = kp[3 * i], x = kp[3 * i + 1], y = kp[3 * i + 2];
    if (l < 0) return;  // an unused slot of orb_quadtree's output (orb_quadtree.cl)
    int W = LV(l, LV_W);
    __global const uchar *c = img + LV(l, LV_IMG_OFF) + y * W + x - HALF_PATCH;
    int16 acc10 = (int16)0, acc01 = (int16)0;  // per lane: sum of u I, and of v I
    for (int v = -HALF_PATCH; v <= HALF_PATCH; v++) {
        __global const uchar *row = c + v * W;
        __constant const short *wm = wmask + 32 * abs(v);
        short16 w0 = vload16(0, wm), w1 = vload16(1, wm);
        short16 p0 = convert_short16(vload16(0, row)), p1 = convert_short16(vload16(0, row + 16));
        short16 in0 = select((short16)0, p0, w0 != (short16)0x7fff), in1 = select((short16)0, p1, w1 != (short16)0x7fff);
        short16 u0 = select(w0, (short16)0, w0 == (short16)0x7fff), u1 = select(w1, (short16)0, w1 == (short16)0x7fff);
        int16 i0 = convert_int16(in0), i1 = convert_int16(in1);
        acc10 += convert_int16(u0) * i0 + convert_int16(u1) * i1;
        acc01 += (int16)v * (i0 + i1);
    }
    int m10 = acc10.s0 + acc10.s1 + acc10.s2 + acc10.s3 + acc10.s4 + acc10.s5 + acc10.s6 + acc10.s7 + acc10.s8 + acc10.s9 +
              acc10.sa + acc10.sb + acc10.sc + acc10.sd + acc10.se + acc10.sf;
    int m01 = acc01.s0 + acc01.s1 + acc01.s2 + acc01.s3 + acc01.s4 + acc01.s5 + acc01.s6 + acc01.s7 + acc01.s8 + acc01.s9 +
              acc01.sa + acc01.sb + acc01.sc + acc01.sd + acc01.se + acc01.sf;
    __global int *o = out + 10 * i;  // 8 descriptor words, m10, m01
    o[8] = m10;
    o[9] = m01;
    float a, b;
    rotation_of_moments(m10, m01, &a, &b);
    __global const uchar *bc = blurred + LV(l, LV_IMG_OFF) + y * W + x;
    float16 fa = (float16)a, fb = (float16)b;
    for (int g = 0; g < 16; g++) {  // pairs 16 g .. 16 g + 15; pattern rows: ax, ay, bx, by (16 each)
        __constant const float *pg = pattern + 64 * g;
        float16 ax = vload16(0, pg), ay = vload16(1, pg), bx = vload16(2, pg), by = vload16(3, pg);
        int16 ia = convert_int16_rte(ax * fb + ay * fa) * (int16)W + convert_int16_rte(ax * fa - ay * fb);
        int16 ib = convert_int16_rte(bx * fb + by * fa) * (int16)W + convert_int16_rte(bx * fa - by * fb);
#ifdef ORB_GATHER512
        // AVX-512 gathers of 16 dwords at the 16 pixels (the low byte is the pixel; the 3 bytes past
        // it lie inside the level or the buffer's slack), one compare to a 16-bit mask
        uint bits = less16(gather16(bc, ia), gather16(bc, ib));
#else
        int oa[16], ob[16];
        vstore16(ia, 0, oa);
        vstore16(ib, 0, ob);
        uint bits = 0;
        for (int k = 0; k < 16; k++) bits |= (uint)(bc[oa[k]] < bc[ob[k]]) << k;
#endif
        if (g & 1)
            o[g >> 1] = as_int(as_uint(o[g >> 1]) | (bits << 16));
        else
            o[g >> 1] = as_int(bits);
    }
}
