// CUDA kernels of orb_extract, equivalent to orb.cl: the same layout (level table, score map,
// corner keys, output rows) and the same math (orb_math.cl is prepended by the host with
// ORB_FN = "__device__ inline" and non-contracting float intrinsics). Where orb.cl works in
// explicit 16-lane vectors for CPUs, these kernels loop over the 16 pixels of a chunk in scalars
// (SIMT hardware vectorizes across threads); orb_describe is one thread per keypoint.
// Host-defined as for orb.cl: MIN_TH, INI_TH, CELL_WG, BLUR_ROWS, BK0..BK3, LV_*.
// NOTE: written for CuPy's RawModule (NVRTC); it has never been compiled or run on an NVIDIA GPU
// in this project's development (no GPU here; docs/accelerators.md). tests/unit checks only that
// it parses as C++ against a stub of the CUDA built-ins.

__device__ inline int cell_emit(ORB_U64 *keys, int cap, ORB_U64 key)
{
    int at = (int)atomicAdd((unsigned int *)keys, 1u);  // keys[0]'s low word: the corner count
    if (at < cap) keys[1 + at] = key;
    return at;
}

extern "C" __global__ void fast_scores(const uchar *img, const int *lv, int n_levels, int n_items, uchar *smap,
                                       int *strong, int n_cells, ORB_U64 *keys)
{
    int id = blockIdx.x * blockDim.x + threadIdx.x;
    if (id < n_cells) strong[id] = 0;
    if (id == 0) keys[0] = 0;
    if (id >= n_items) return;
    int l = level_of(lv, n_levels, LV_ITEM_BASE, id);
    int local_id = id - LV(l, LV_ITEM_BASE);
    int chunks = LV(l, LV_MAP_STRIDE) / 16;
    int y = local_id / chunks, x0 = (local_id - y * chunks) * 16;
    int rw = LV(l, LV_REG_W), rh = LV(l, LV_REG_H), W = LV(l, LV_W);
    uchar *out = smap + LV(l, LV_MAP_OFF) + y * LV(l, LV_MAP_STRIDE) + x0;
    const uchar *p = img + LV(l, LV_IMG_OFF) + (y + REGION_OFF) * W + x0 + REGION_OFF;
    for (int i = 0; i < 16; i++) {
        int x = x0 + i, v = 0;
        if (y >= FAST_BORDER && y < rh - FAST_BORDER && x >= FAST_BORDER && x < rw - FAST_BORDER) {
            int px[16];
            for (int k = 0; k < 16; k++) px[k] = p[i + CIRCLE_Y[k] * W + CIRCLE_X[k]];
            v = fast_score1(p[i], px);
            v = v >= MIN_TH ? v : 0;
        }
        out[i] = (uchar)v;
    }
}

extern "C" __global__ void fast_strong(const uchar *smap, const int *lv, int n_levels, int n_items, ORB_U64 *keys, int cap,
                                       int *strong)
{
    int id = blockIdx.x * blockDim.x + threadIdx.x;
    if (id >= n_items) return;
    int l = level_of(lv, n_levels, LV_ITEM_BASE, id);
    int local_id = id - LV(l, LV_ITEM_BASE);
    int ms = LV(l, LV_MAP_STRIDE);
    int chunks = ms / 16;
    int y = local_id / chunks, x0 = (local_id - y * chunks) * 16;
    if (y < FAST_BORDER || y >= LV(l, LV_REG_H) - FAST_BORDER) return;
    int wc = LV(l, LV_WCELL), hc = LV(l, LV_HCELL), base = LV(l, LV_CELL_BASE) + ((y - FAST_BORDER) / hc) * LV(l, LV_NCOLS);
    for (int i = 0; i < 16; i++) {
        const uchar *q = smap + LV(l, LV_MAP_OFF) + y * ms + x0 + i;
        int s = q[0];
        if (s >= INI_TH && s > q[-1] && s > q[1] && s > q[-ms - 1] && s > q[-ms] && s > q[-ms + 1] && s > q[ms - 1] &&
            s > q[ms] && s > q[ms + 1]) {
            cell_emit(keys, cap, corner_key(l, x0 + i, y, s));
            strong[base + (x0 + i - FAST_BORDER) / wc] = 1;
        }
    }
}

extern "C" __global__ void fast_weak(const uchar *img, const uchar *smap, const int *lv, int n_levels, ORB_U64 *keys, int cap,
                                     const int *strong)
{
    int c = blockIdx.x;
    int l = level_of(lv, n_levels, LV_CELL_BASE, c);
    int ncols = LV(l, LV_NCOLS), k = c - LV(l, LV_CELL_BASE);
    int ci = k / ncols, cj = k - ci * ncols;
    int rw = LV(l, LV_REG_W), rh = LV(l, LV_REG_H), wc = LV(l, LV_WCELL), hc = LV(l, LV_HCELL);
    int tx0 = cj * wc, ty0 = ci * hc, mstride = LV(l, LV_MAP_STRIDE);
    if (strong[c]) return;
    int first = LV(l, LV_CELL_BASE), last = first + ncols * LV(l, LV_NROWS) - 1;
    strip_t st = strip_of(strong, c, first, last, ncols, wc, hc, tx0, ty0, rw, rh);
    const uchar *limg = img + LV(l, LV_IMG_OFF), *sm = smap + LV(l, LV_MAP_OFF);
    int W = LV(l, LV_W);
    for (int ly = FAST_BORDER; ly < st.valid_h - FAST_BORDER; ly++) {
        for (int lx = FAST_BORDER + threadIdx.x; lx < st.valid_w - FAST_BORDER; lx += blockDim.x) {
            int x = tx0 + lx, y = ty0 + ly;
            int v = weak_corner(limg, W, rw, rh, &st, sm + y * mstride + x, mstride, lx, ly);
            if (v) cell_emit(keys, cap, corner_key(l, x, y, v));
        }
    }
}

extern "C" __global__ void orb_blur(const uchar *img, const int *lv, int n_levels, int n_items, uchar *out)
{
    int id = blockIdx.x * blockDim.x + threadIdx.x;
    if (id >= n_items) return;
    int l = level_of(lv, n_levels, LV_BLUR_BASE, id);
    int W = LV(l, LV_W), H = LV(l, LV_H);
    int chunks = (W + 15) / 16;
    int k = id - LV(l, LV_BLUR_BASE);
    int yb = k / chunks, x0 = (k - yb * chunks) * 16;
    const uchar *src = img + LV(l, LV_IMG_OFF);
    const float taps[4] = {BK0, BK1, BK2, BK3};
    for (int y = yb * BLUR_ROWS; y < min(yb * BLUR_ROWS + BLUR_ROWS, H); y++) {
        for (int x = x0; x < min(x0 + 16, W); x++) {
            float h[7];
            for (int r = 0; r < 7; r++) {
                const uchar *row = src + reflect101(y + r - 3, H) * W;
                float p[7];
                for (int t = 0; t < 7; t++) p[t] = (float)row[reflect101(x + t - 3, W)];
                h[r] = blur_taps(p, taps);
            }
            int v = ORB_RINT(blur_column(h, taps));
            out[LV(l, LV_IMG_OFF) + y * W + x] = (uchar)min(max(v, 0), 255);
        }
    }
}

// pattern: 16 groups of (ax[16], ay[16], bx[16], by[16]) floats, as opencl_orb.pattern_vectors;
// umax: the circle's half-widths per row offset 0..15 (features/orientation.circle_umax).
extern "C" __global__ void orb_describe(const uchar *img, const uchar *blurred, const int *lv, const int *kp, int n_kp,
                                        const float *pattern, const int *umax, int *out)
{
    int i = blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n_kp) return;
    int l = kp[3 * i], x = kp[3 * i + 1], y = kp[3 * i + 2];
    int W = LV(l, LV_W);
    const uchar *c = img + LV(l, LV_IMG_OFF) + y * W + x;
    int m10 = 0, m01 = 0;
    for (int u = -HALF_PATCH; u <= HALF_PATCH; u++) m10 += u * c[u];
    for (int v = 1; v <= HALF_PATCH; v++) {
        int d = umax[v], vs = 0;
        for (int u = -d; u <= d; u++) {
            int up = c[u + v * W], dn = c[u - v * W];
            vs += up - dn;
            m10 += u * (up + dn);
        }
        m01 += v * vs;
    }
    int *o = out + 10 * i;  // 8 descriptor words, m10, m01
    o[8] = m10;
    o[9] = m01;
    float a, b;
    rotation_of_moments(m10, m01, &a, &b);
    const uchar *bc = blurred + LV(l, LV_IMG_OFF) + y * W + x;
    for (int w = 0; w < 8; w++) {
        unsigned int word = 0;
        for (int bit = 0; bit < 32; bit++) {
            int j = 32 * w + bit, g = j >> 4, k = j & 15;
            const float *pg = pattern + 64 * g;
            int oa = rotated_offset(pg[k], pg[16 + k], a, b, W);
            int ob = rotated_offset(pg[32 + k], pg[48 + k], a, b, W);
            word |= (unsigned int)(bc[oa] < bc[ob]) << bit;
        }
        o[w] = (int)word;
    }
}
