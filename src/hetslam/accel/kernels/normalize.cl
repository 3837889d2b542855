// Normalize (the paper's section 4.2, eqs. 1-5; ORB-SLAM2 Initializer::Normalize), both frames in
// one launch: work-group 0 normalizes frame 1, work-group 1 frame 2 (n2 == 0: one frame).
// The host defines, before this file:
//   NREAL / NREAL2     float/float2 (the normalize job, as the paper) or double/double2 (inside ransac_hf)
//   NORMALIZE_KERNEL   the kernel's name;  NWG  the work-group size (a power of two)
//   PTS_SPACE          __constant (the paper: keypoints read through constant memory) or __global
//                      when the device's constant buffer is too small
//   FPGA_VARIANT       adds the Intel FPGA SDK attributes; NSIMD = num_simd_work_items
// Output: normalized points in the same layout, and per frame (mean x, mean y, sx, sy).

#ifdef FPGA_VARIANT
#define NORMALIZE_ATTRS __attribute__((reqd_work_group_size(NWG, 1, 1))) __attribute__((num_simd_work_items(NSIMD)))
#else
#define NORMALIZE_ATTRS __attribute__((reqd_work_group_size(NWG, 1, 1)))
#endif

// The paper's accumulation approach (4.2.2): each work-item adds the element an offset away,
// offset starts at work_group_size / 2 and halves until < 1, with a local barrier between steps.
#define OFFSET_HALVING_SUM(acc, lid, result)                      \
    for (int offset = NWG / 2; offset > 0; offset >>= 1) {      \
        if ((lid) < offset) (acc)[(lid)] += (acc)[(lid) + offset]; \
        barrier(CLK_LOCAL_MEM_FENCE);                             \
    }                                                             \
    result = (acc)[0];                                            \
    barrier(CLK_LOCAL_MEM_FENCE);

__kernel NORMALIZE_ATTRS void NORMALIZE_KERNEL(PTS_SPACE const NREAL2 *restrict kpts, const int n1, const int n2,
                                               __global NREAL2 *restrict out, __global NREAL *restrict params,
                                               __local NREAL2 *restrict lm_kpts, __local NREAL2 *restrict acc)
{
    const int frame = get_group_id(0);
    const int lid = get_local_id(0);
    const int first = frame == 0 ? 0 : n1;
    const int n = frame == 0 ? n1 : n2;

    // preload the packetized keypoints (float2 / double2) into local memory
    for (int i = lid; i < n; i += NWG) lm_kpts[i] = kpts[first + i];
    barrier(CLK_LOCAL_MEM_FENCE);

    NREAL2 s = (NREAL2)(0, 0);
    for (int i = lid; i < n; i += NWG) s += lm_kpts[i];
    acc[lid] = s;
    barrier(CLK_LOCAL_MEM_FENCE);
    NREAL2 total;
    OFFSET_HALVING_SUM(acc, lid, total)
    const NREAL2 mean = total / (NREAL)n;  // eq. 1

    NREAL2 d = (NREAL2)(0, 0);
    for (int i = lid; i < n; i += NWG) d += fabs(lm_kpts[i] - mean);
    acc[lid] = d;
    barrier(CLK_LOCAL_MEM_FENCE);
    OFFSET_HALVING_SUM(acc, lid, total)
    // eq. 2 divided by N as ORB-SLAM2 does (meanDevX /= N), then eq. 4
    const NREAL2 scale = (NREAL2)(1, 1) / (total / (NREAL)n);

    for (int i = lid; i < n; i += NWG) out[first + i] = (lm_kpts[i] - mean) * scale;  // eq. 3
    if (lid == 0) {
        params[4 * frame + 0] = mean.x;
        params[4 * frame + 1] = mean.y;
        params[4 * frame + 2] = scale.x;
        params[4 * frame + 3] = scale.y;
    }
}
#undef NORMALIZE_ATTRS
#undef OFFSET_HALVING_SUM
