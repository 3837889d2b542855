// orb_quadtree: ORB-SLAM2's DistributeOctTree on the device, one work-item per pyramid level, as
// plain sequential C (features/quadtree.py's algorithm step for step: path codes, neighbour depths,
// node counts per depth, the rounds, the biggest-first last round, the strongest corner per node).
// Why on the device: it removes the host's wait for the corners, the read of every corner and the
// host's quadtree between the FAST kernels and orb_describe (one wait per job instead of two). On
// PoCL's CPU device a work-item is compiled C, so the sequential loops are cheap; on a GPU the
// host quadtree is used instead (opencl_orb.OrbPipeline.device_quadtree). OpenCL only: orb.cu's
// job keeps the host quadtree (CUDA never compiled here).
//
// keys: keys[0] the corner count (low int), then the corners (level << 34 | y << 21 | x << 8 |
// score, region pixels) in any order. qlv: QT_STRIDE ints per level (x table offset, y table
// offset, depth, budget, first output slot, output slots, code bits). xpart / ypart: the path
// tables of features/quadtree._path_tables (code = xpart[x] + ypart[y] < 2^30). scratch: 2 ulongs,
// marks: 2 chars per corner. Out, in one int buffer qo (one read): n_slots slots (level, x, y) in
// level pixels (level -1: no keypoint; orb_describe reads these), then n_slots scores, then per level
// the kept count (-1 where its slots did not suffice), then the corner count. Each level's kept
// keypoints lie row-major in its slots: the reference's order.

// (QT_STRIDE is a host define: opencl_orb.QT_STRIDE)
#define KEY_LOW 0x3FFFFFFFFUL  // y, x, score of a key

// LSD radix sort (8 bits a pass, stable) of n ulongs by bits [lo, lo + nbits); returns the array
// that holds the result (src or tmp).
inline __global ulong *qt_radix(__global ulong *src, __global ulong *tmp, int n, int lo, int nbits)
{
    uint hist[256];
    for (int sh = lo; sh < lo + nbits; sh += 8) {
        for (int d = 0; d < 256; d++) hist[d] = 0;
        for (int i = 0; i < n; i++) hist[(uint)(src[i] >> sh) & 255u]++;
        uint sum = 0;
        for (int d = 0; d < 256; d++) {
            uint c = hist[d];
            hist[d] = sum;
            sum += c;
        }
        for (int i = 0; i < n; i++) {
            ulong v = src[i];
            tmp[hist[(uint)(v >> sh) & 255u]++] = v;
        }
        __global ulong *t = src;
        src = tmp;
        tmp = t;
    }
    return src;
}

__kernel void orb_quadtree(__global const ulong *restrict keys, const int cap, const int n_levels,
                           __global const int *restrict qlv, __global const uint *restrict xpart,
                           __global const uint *restrict ypart, __global ulong *restrict scratch,
                           __global char *restrict marks, const int n_slots, __global int *restrict qo)
{
    int l = get_global_id(0);
    if (l >= n_levels) return;
    __global int *kp = qo, *kp_score = qo + 3 * n_slots, *status = kp_score + n_slots;
    if (l == 0) status[n_levels] = ((__global const int *)keys)[0];
    int count = min(((__global const int *)keys)[0], cap);
    __global const ulong *k = keys + 1;
    __global const int *q = qlv + QT_STRIDE * l;
    int xo = q[0], yo = q[1], depth = q[2], budget = q[3], slot0 = q[4], slots = q[5], codebits = q[6];
    int n = 0, off = 0;  // this level's corners, and those of the levels before (its scratch offset)
    for (int i = 0; i < count; i++) {
        int kl = (int)(k[i] >> 34);
        n += kl == l;
        off += kl < l;
    }
    __global ulong *a = scratch + 2 * off, *b = a + n;
    __global char *shared = marks + 2 * off, *fd = shared + n;
    int m = 0;
    for (int i = 0; i < count && m < n; i++) {  // (path code << 34) | y, x, score
        ulong key = k[i];
        if ((int)(key >> 34) != l) continue;
        uint y = (uint)(key >> 21) & 0x1FFFu, x = (uint)(key >> 8) & 0x1FFFu;
        ulong code = (ulong)xpart[xo + x] + (ulong)ypart[yo + y];
        a[m++] = (code << 34) | (key & KEY_LOW);
    }
    // corners by path: every node is a run (codes are distinct)
    a = qt_radix(a, b, n, 34, codebits);
    b = (a == scratch + 2 * off) ? a + n : scratch + 2 * off;
    int kept = 0, over = 0;
    if (budget > 0 && n > 0) {
        // shared[i]: deepest depth at which corners i and i+1 are in one node (-1: two strips);
        // nodes[r]: nodes at depth r; multi[r]: those holding more than one corner
        int nodes[40], multi[40];
        int W = depth + 2;
        for (int r = 0; r < W; r++) nodes[r] = multi[r] = 0;
        int prev = -1;
        for (int i = 0; i + 1 < n; i++) {
            ulong diff = (a[i] >> 34) ^ (a[i + 1] >> 34);
            int bits = 64 - (int)clz(diff);
            int s = diff == 0 ? depth : max(depth - (bits + 1) / 2, -1);
            shared[i] = (char)s;
            nodes[s + 1]++;
            if (prev < s) {  // a run of shared >= r starts here for r in (prev, s]
                multi[prev + 1]++;
                multi[s + 1]--;
            }
            prev = s;
            fd[i] = 0;
        }
        fd[n - 1] = 0;
        int cn = 1, cm = 0;
        for (int r = 0; r < W; r++) {
            cn += nodes[r];
            nodes[r] = cn;
            cm += multi[r];
            multi[r] = cm;
        }
        // ORB-SLAM2's rounds (quadtree._final_depths): every corner ends at depth `base`, or deeper
        // where the last round's biggest-first splitting marked it in fd
        int base = 0, r = 0;
        if (n > 1) {
            while (r + 1 < W && multi[r] > 0) {
                r++;
                base = r;
                int n_now = nodes[r];
                if (n_now >= budget || n_now == nodes[r - 1]) break;
                if (n_now + 3 * multi[r] > budget) {
                    for (;;) {
                        // nodes at depth r with more than one corner: runs of shared >= r, packed
                        // as (n - size) << 32 | start, in start order, then sorted biggest first
                        // (stable: starts ascending on equal sizes)
                        int G = 0;
                        for (int i = 0; i + 1 < n;) {
                            if (shared[i] >= r) {
                                int s = i;
                                while (i + 1 < n && shared[i] >= r) i++;
                                b[G++] = ((ulong)(n - (i + 1 - s)) << 32) | (ulong)s;
                            } else {
                                i++;
                            }
                        }
                        if (G == 0) break;
                        int nb = 32 - (int)clz((uint)n);
                        __global ulong *g = qt_radix(b, b + G, G, 32, nb);
                        long total = n_now;
                        int reached = 0;
                        for (int j = 0; j < G; j++) {
                            int s = (int)(g[j] & 0xFFFFFFFFUL), size = n - (int)(g[j] >> 32);
                            int gain = 0;  // children - 1
                            for (int i = s; i < s + size - 1; i++) gain += shared[i] == r;
                            total += gain;
                            for (int i = s; i < s + size; i++) fd[i] = (char)(r + 1);
                            if (total >= budget) {
                                reached = 1;
                                break;
                            }
                        }
                        if (reached || total == n_now) break;
                        n_now = (int)total;
                        r++;
                    }
                    break;
                }
            }
        }
        // node boundaries between neighbours, the strongest corner of every node (the first on ties,
        // as ORB-SLAM2's strict '>'), collected in b in path order, then sorted row-major (by y, x)
        int best = 0, bs = (int)(a[0] & 0xFFUL);
        int d_prev = max(base, (int)fd[0]);
        for (int i = 1; i <= n; i++) {
            int d_i = i < n ? max(base, (int)fd[i]) : 0;
            if (i == n || shared[i - 1] < min(d_i, d_prev)) {
                b[kept++] = a[best] & KEY_LOW;
                if (i < n) {
                    best = i;
                    bs = (int)(a[i] & 0xFFUL);
                }
            } else if ((int)(a[i] & 0xFFUL) > bs) {
                best = i;
                bs = (int)(a[i] & 0xFFUL);
            }
            d_prev = d_i;
        }
        __global ulong *rows = qt_radix(b, a, kept, 8, 26);  // (a is free now; kept <= n)
        over = kept > slots;
        for (int j = 0; j < kept && j < slots; j++) {
            ulong v = rows[j];
            __global int *o = kp + 3 * (slot0 + j);
            o[0] = l;
            o[1] = (int)((v >> 8) & 0x1FFFUL) + REGION_OFF;
            o[2] = (int)((v >> 21) & 0x1FFFUL) + REGION_OFF;
            kp_score[slot0 + j] = (int)(v & 0xFFUL);
        }
    }
    for (int j = min(kept, slots); j < slots; j++) kp[3 * (slot0 + j)] = -1;
    status[l] = over ? -1 : kept;
}
