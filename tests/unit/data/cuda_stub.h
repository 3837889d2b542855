// Host-C++ stand-ins for the CUDA built-ins kernels/orb.cu uses, so g++ can parse and type-check it
// (tests/unit/test_accel_orb_results.py). Declarations only: nothing here runs.
#include <cmath>
#define __global__
#define __device__
#define __constant__
struct hs_dim3 { unsigned int x, y, z; };
extern hs_dim3 blockIdx, threadIdx, blockDim;
unsigned int atomicAdd(unsigned int *p, unsigned int v);
int __float2int_rn(float x);
float __fmul_rn(float a, float b);
float __fadd_rn(float a, float b);
float __fsub_rn(float a, float b);
float __fmaf_rn(float a, float b, float c);
inline int min(int a, int b) { return a < b ? a : b; }
inline int max(int a, int b) { return a > b ? a : b; }
