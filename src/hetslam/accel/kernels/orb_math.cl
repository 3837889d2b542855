// orb_extract's device math shared by kernels/orb.cl (OpenCL) and kernels/orb.cu (CUDA), the way
// hf_math.cl serves ransac_hf: plain C, scalars and private arrays only. The host defines first:
//   ORB_FN      "inline" (OpenCL) or "__device__ inline" (CUDA)
//   ORB_GLOBAL  "__global" (OpenCL) or nothing (CUDA)
//   ORB_CONST   "__constant" (OpenCL) or "__constant__" (CUDA), for the file-scope tables
//   ORB_RINT(x) float -> int rounded half to even (convert_int_rte / __float2int_rn)
//   ORB_MUL, ORB_ADD, ORB_SUB  float ops never fused into an fma (OpenCL: FP_CONTRACT OFF and the
//               plain operators; CUDA: __fmul_rn, __fadd_rn, __fsub_rn, which nvcc does not contract)
//   ORB_FMA(a, b, c)  a fused multiply-add rounded once (fma / __fmaf_rn)
//   MIN_TH, HAVE_FP64 (where the device has doubles), LV_STRIDE and the LV_* level-table fields
// and the types uchar and ORB_U64.

#define FAST_BORDER 3
#define REGION_OFF 16  // EDGE_THRESHOLD - FAST_BORDER: the detection region's corner in the level image
#define CELL_OVERLAP 6
#define HALF_PATCH 15

// level table, LV_STRIDE ints per level (filled by accel/opencl_orb.py orb_layout)
#define LV(l, f) lv[(l) * LV_STRIDE + (f)]

ORB_FN int level_of(ORB_GLOBAL const int *lv, int n_levels, int field, int id)
{
    int l = 0;
    while (l + 1 < n_levels && id >= LV(l + 1, field)) l++;
    return l;
}

// ---- FAST score -------------------------------------------------------------------------------
// cv2's cornerScore<16>: the max over the 16 arcs of 9 circle pixels of min(d), for d = centre -
// circle (centre brighter) and for -d (darker), minus one: the largest threshold t at which the
// pixel is a FAST corner; it does not depend on the threshold FAST runs with. min over 9
// consecutive by doubling: runs of 2, 4, 8, then one more (T: int, or an OpenCL vector type).
#define ARC9_MAX_MIN(T, d, out)                                                  \
    {                                                                            \
        T m2[16], m4[16];                                                        \
        for (int k = 0; k < 16; k++) m2[k] = min(d[k], d[(k + 1) & 15]);        \
        for (int k = 0; k < 16; k++) m4[k] = min(m2[k], m2[(k + 2) & 15]);      \
        out = min(min(m4[0], m4[4]), d[8]);                                      \
        for (int k = 1; k < 16; k++) out = max(out, min(min(m4[k], m4[(k + 4) & 15]), d[(k + 8) & 15])); \
    }

ORB_CONST int CIRCLE_X[16] = {0, 1, 2, 3, 3, 3, 2, 1, 0, -1, -2, -3, -3, -3, -2, -1};
ORB_CONST int CIRCLE_Y[16] = {3, 3, 2, 1, 0, -1, -2, -3, -3, -3, -2, -1, 0, 1, 2, 3};

// One pixel's score from its centre value and its 16 circle values.
ORB_FN int fast_score1(int c, const int *px)
{
    int d[16], nd[16];
    for (int k = 0; k < 16; k++) {
        d[k] = c - px[k];
        nd[k] = -d[k];
    }
    int a, b;
    ARC9_MAX_MIN(int, d, a)
    ARC9_MAX_MIN(int, nd, b)
    return max(a, b) - 1;
}

// A corner's sort key: level, y, x (region pixels), score; sorted keys are the reference's order.
ORB_FN ORB_U64 corner_key(int l, int x, int y, int s)
{
    return ((ORB_U64)l << 34) | ((ORB_U64)y << 21) | ((ORB_U64)x << 8) | (ORB_U64)s;
}

// ---- the weak cells' strip --------------------------------------------------------------------
// features/fast_cells.py lays the sub-images (tiles) of a level's weak cells side by side in one
// strip, in row-major cell order, zero-padded past the region, and runs FAST(minThFAST) on the
// strip once: a score 2 px inside a tile (a non-max-suppression neighbour of the tile's first
// valid column or row) is then computed with the neighbouring tile's pixels, or zeros, or not at
// all at the strip's ends. These functions give the strip's pixels and scores.
typedef struct {
    int tx0, ty0;  // the tile's corner in region pixels
} tile_t;

typedef struct {
    tile_t prev, self, next;  // this tile and its neighbours in the strip
    int has_prev, has_next;
    int tile_w, tile_h, valid_w, valid_h;
} strip_t;

// The strip's neighbours of weak cell c: the nearest weak cells before and after it in its level.
ORB_FN strip_t strip_of(ORB_GLOBAL const int *strong, int c, int first, int last, int ncols, int wc, int hc,
                        int tx0, int ty0, int rw, int rh)
{
    strip_t s;
    int cp = c - 1, cn = c + 1;
    while (cp >= first && strong[cp]) cp--;
    while (cn <= last && strong[cn]) cn++;
    s.has_prev = cp >= first;
    s.has_next = cn <= last;
    s.self.tx0 = tx0;
    s.self.ty0 = ty0;
    s.prev = s.self;
    s.next = s.self;
    if (s.has_prev) {
        int k = cp - first, r = k / ncols;
        s.prev.tx0 = (k - r * ncols) * wc;
        s.prev.ty0 = r * hc;
    }
    if (s.has_next) {
        int k = cn - first, r = k / ncols;
        s.next.tx0 = (k - r * ncols) * wc;
        s.next.ty0 = r * hc;
    }
    s.tile_w = wc + CELL_OVERLAP;
    s.tile_h = hc + CELL_OVERLAP;
    s.valid_w = min(s.tile_w, rw - tx0);
    s.valid_h = min(s.tile_h, rh - ty0);
    return s;
}

ORB_FN int strip_px(ORB_GLOBAL const uchar *img, int W, int rw, int rh, const strip_t *s, int lx, int ly)
{
    tile_t t = s->self;
    if (lx < 0) {
        t = s->prev;
        lx += s->tile_w;
    } else if (lx >= s->tile_w) {
        t = s->next;
        lx -= s->tile_w;
    }
    int x = t.tx0 + lx, y = t.ty0 + ly;
    return (x < rw && y < rh) ? img[(y + REGION_OFF) * W + x + REGION_OFF] : 0;
}

// Stored score (>= MIN_TH, else 0) at strip position (lx, ly) of the tile, for positions on the
// tile's rim (1 px outside its valid corner area); inside it the strip's score is the region's.
ORB_FN int rim_score(ORB_GLOBAL const uchar *img, int W, int rw, int rh, const strip_t *s, int lx, int ly)
{
    if (ly < FAST_BORDER || ly >= s->tile_h - FAST_BORDER) return 0;  // strip rows FAST never evaluates
    if (lx < FAST_BORDER && !s->has_prev) return 0;                     // the strip's first columns
    if (lx >= s->tile_w - FAST_BORDER && !s->has_next) return 0;        // and its last ones
    int px[16];
    for (int k = 0; k < 16; k++) px[k] = strip_px(img, W, rw, rh, s, lx + CIRCLE_X[k], ly + CIRCLE_Y[k]);
    int v = fast_score1(strip_px(img, W, rw, rh, s, lx, ly), px);
    return v >= MIN_TH ? v : 0;
}

// FAST(minThFAST) corner at tile position (lx, ly) (inside the valid area) with the strip's
// non-max suppression: its score, or 0. q points at its entry in the region's score map (its own
// score there is the strip's: its circle lies inside the tile's valid part).
ORB_FN int weak_corner(ORB_GLOBAL const uchar *img, int W, int rw, int rh, const strip_t *s,
                       ORB_GLOBAL const uchar *q, int mstride, int lx, int ly)
{
    int v = q[0];
    if (v < MIN_TH) return 0;
    for (int dy = -1; dy <= 1; dy++) {
        for (int dx = -1; dx <= 1; dx++) {
            if (dx == 0 && dy == 0) continue;
            int nx = lx + dx, ny = ly + dy;
            int inner = nx >= FAST_BORDER && nx < s->valid_w - FAST_BORDER && ny >= FAST_BORDER &&
                        ny < s->valid_h - FAST_BORDER;
            int sn = inner ? q[dy * mstride + dx] : rim_score(img, W, rw, rh, s, nx, ny);
            if (sn >= v) return 0;
        }
    }
    return v;
}

// ---- smoothing, orientation, descriptor ---------------------------------------------------------
ORB_FN int reflect101(int i, int n)
{
    i = i < 0 ? -i : i;
    return i >= n ? 2 * n - 2 - i : i;
}

// cv2.ORB's row filter on 7 taps p[0..6] with the float kernel k[0..3] (symmetric): k0 p0, then
// one fma per tap in order; the column filter: k3 h3, then fma of the symmetric pairs' sums.
ORB_FN float blur_taps(const float *p, const float *k)
{
    float s = ORB_MUL(k[0], p[0]);
    s = ORB_FMA(p[1], k[1], s);
    s = ORB_FMA(p[2], k[2], s);
    s = ORB_FMA(p[3], k[3], s);
    s = ORB_FMA(p[4], k[2], s);
    s = ORB_FMA(p[5], k[1], s);
    s = ORB_FMA(p[6], k[0], s);
    return s;
}

ORB_FN float blur_column(const float *h, const float *k)
{
    float v = ORB_MUL(k[3], h[3]);
    v = ORB_FMA(ORB_ADD(h[4], h[2]), k[2], v);
    v = ORB_FMA(ORB_ADD(h[5], h[1]), k[1], v);
    v = ORB_FMA(ORB_ADD(h[6], h[0]), k[0], v);
    return v;
}

// The descriptor's rotation from the intensity-centroid moments, as the reference computes the
// angle (double atan2 in degrees, [0, 360)) and cv2.ORB.compute uses it (the angle as float,
// times (float)(pi/180), cos and sin rounded to float).
ORB_FN void rotation_of_moments(int m10, int m01, float *a, float *b)
{
#ifdef HAVE_FP64
    double deg = atan2((double)m01, (double)m10) * (180.0 / M_PI);
    if (deg < 0.0) deg += 360.0;
    if (deg >= 360.0) deg = 0.0;
    float ang = ORB_MUL((float)deg, (float)(M_PI / 180.0));
    *a = (float)cos((double)ang);
    *b = (float)sin((double)ang);
#else
    float deg = ORB_MUL(atan2((float)m01, (float)m10), (float)(180.0 / M_PI));
    if (deg < 0.0f) deg += 360.0f;
    if (deg >= 360.0f) deg = 0.0f;
    float ang = ORB_MUL(deg, (float)(M_PI / 180.0));
    *a = cos(ang);
    *b = sin(ang);
#endif
}

// Offset (dy * W + dx) of pattern point (px, py) rotated by (a, b), rounded as cv2.ORB.compute:
// x = px a - py b, y = px b + py a, each in float, rounded half to even.
ORB_FN int rotated_offset(float px, float py, float a, float b, int W)
{
    int ix = ORB_RINT(ORB_SUB(ORB_MUL(px, a), ORB_MUL(py, b)));
    int iy = ORB_RINT(ORB_ADD(ORB_MUL(px, b), ORB_MUL(py, a)));
    return iy * W + ix;
}
