// The device-side glue of one sampling-controller step, so that a whole step (sampling, rollout,
// temperature, weights, shares, blend, re-roll) is a fixed sequence of launches on fixed buffers that a
// CUDA graph can capture and replay (mmppi/device_step.py). REAL is defined by the loader.
// Every per-step scalar lives in device memory: a replayed graph cannot take new kernel arguments.

#define STEP_THREADS 256

// p_rows[r, c] = p[c] for every row r and every column c outside [w0, w1) (each row keeps its own weight
// block). grid (ceil(n_p / 256), n_rows).
extern "C" __global__ void fill_rows(const REAL *__restrict__ p, REAL *__restrict__ rows, int n_p, int w0,
                                     int w1) {
    int c = blockIdx.x * blockDim.x + threadIdx.x;
    if (c >= n_p || (c >= w0 && c < w1)) return;
    rows[(long)blockIdx.y * n_p + c] = p[c];
}

// eps[d, cols[i]] = 0 for every d < dim: the unperturbed first sample of each block. grid (n), block 128.
extern "C" __global__ void zero_columns(REAL *__restrict__ eps, int dim, int ld, const long *__restrict__ cols) {
    long j = cols[blockIdx.x];
    for (int d = threadIdx.x; d < dim; d += blockDim.x) eps[(long)d * ld + j] = (REAL)0;
}

// dst[d, col0 + i] = src[d, idx[i]] for d < dim (the applied inputs of the plot samples, re-rolled for
// their trajectories). grid (n), block 128.
extern "C" __global__ void gather_columns(const REAL *__restrict__ src, int ld_src, const long *__restrict__ idx,
                                          REAL *__restrict__ dst, int ld_dst, int col0, int dim) {
    long j = idx[blockIdx.x];
    for (int d = threadIdx.x; d < dim; d += blockDim.x)
        dst[(long)d * ld_dst + col0 + blockIdx.x] = src[(long)d * ld_src + j];
}

// Order-preserving map of a float to an unsigned int (negative floats reversed).
__device__ __forceinline__ unsigned int float_key(float f) {
    unsigned int b = __float_as_uint(f);
    return (b & 0x80000000U) ? ~b : (b | 0x80000000U);
}

__device__ __forceinline__ float key_float(unsigned int k) {
    return __uint_as_float((k & 0x80000000U) ? (k & 0x7fffffffU) : ~k);
}

// The "spread" temperature (mmppi.weights.temperature) on the device, one block of STEP_THREADS:
//   n = min(n_elite, number of finite costs); lambda = max(lambda0, scale (S_(n) - min S)),
// S_(n) the n-th smallest finite cost (radix select, four 8-bit passes); lambda0 when no cost is finite.
extern "C" __global__ void temperature_spread(const REAL *__restrict__ cost, int K, int n_elite, float lambda0,
                                              float scale, REAL *__restrict__ lambda_out) {
    __shared__ unsigned int hist[256];
    __shared__ unsigned int s_count, s_min, s_prefix, s_rank;
    const int tid = threadIdx.x;
    if (tid == 0) { s_count = 0; s_min = 0xffffffffU; s_prefix = 0; }
    __syncthreads();
    unsigned int count = 0, mn = 0xffffffffU;
    for (int j = tid; j < K; j += blockDim.x) {
        float c = (float)cost[j];
        if (isfinite(c)) { ++count; mn = min(mn, float_key(c)); }
    }
    atomicAdd(&s_count, count);
    atomicMin(&s_min, mn);
    __syncthreads();
    const unsigned int finite = s_count;
    if (finite == 0) {
        if (tid == 0) lambda_out[0] = (REAL)lambda0;
        return;
    }
    if (tid == 0) s_rank = min((unsigned int)n_elite, finite);  // 1-based rank still to find in the bin
    __syncthreads();
    for (int shift = 24; shift >= 0; shift -= 8) {
        for (int b = tid; b < 256; b += blockDim.x) hist[b] = 0;
        __syncthreads();
        const unsigned int prefix = s_prefix;
        const unsigned int high = shift == 24 ? 0U : (0xffffffffU << (shift + 8));
        for (int j = tid; j < K; j += blockDim.x) {
            float c = (float)cost[j];
            if (!isfinite(c)) continue;
            unsigned int k = float_key(c);
            if ((k & high) == prefix) atomicAdd(&hist[(k >> shift) & 255U], 1U);
        }
        __syncthreads();
        if (tid == 0) {
            unsigned int rank = s_rank, b = 0;
            while (hist[b] < rank) { rank -= hist[b]; ++b; }
            s_rank = rank;
            s_prefix = prefix | (b << shift);
        }
        __syncthreads();
    }
    if (tid == 0) {
        float spread = key_float(s_prefix) - key_float(s_min);
        lambda_out[0] = (REAL)fmaxf(lambda0, scale * spread);
    }
}

// Each mode's share a_m of the total weight (mmppi.weights.mode_shares) and the combined sequence
// blend = sum_m a_m ubar_m, written with the mode means into the re-roll slots: slot 0 and slot S get the
// blend, slots 1+m and S+1+m mode m's mean (nominal and safety roles). One block; M <= 32.
//   rho, eta: (M,) each mode's lowest cost and weight normaliser (mode_weights); lambda: (1,);
//   means: (M, D); shares: (M,) out; blend: (D,) out; r_means: (2 S + 1, D) out.
extern "C" __global__ void shares_blend(const REAL *__restrict__ rho, const REAL *__restrict__ eta,
                                        const REAL *__restrict__ lambda, const REAL *__restrict__ means,
                                        int M, int D, int S, REAL *__restrict__ shares, REAL *__restrict__ blend,
                                        REAL *__restrict__ r_means) {
    __shared__ float a[32];
    if (threadIdx.x == 0) {
        const float inf = __int_as_float(0x7f800000);
        float lo = inf;
        for (int m = 0; m < M; ++m) if (isfinite((float)rho[m])) lo = fminf(lo, (float)rho[m]);
        float la[32], top = -inf;
        for (int m = 0; m < M; ++m) {
            float r = (float)rho[m], e = (float)eta[m];
            // r > lo only: a lambda below float's range reads as 0, and 0 / 0 would be NaN
            la[m] = (isfinite(r) && e > 0.0f) ? logf(e) - (r > lo ? (r - lo) / (float)lambda[0] : 0.0f) : -inf;
            top = fmaxf(top, la[m]);
        }
        float sum = 0.0f;
        for (int m = 0; m < M; ++m) { a[m] = isfinite(top) ? expf(la[m] - top) : 0.0f; sum += a[m]; }
        for (int m = 0; m < M; ++m) { a[m] = sum > 0.0f ? a[m] / sum : 0.0f; shares[m] = (REAL)a[m]; }
    }
    __syncthreads();
    for (int d = threadIdx.x; d < D; d += blockDim.x) {
        float b = 0.0f;
        for (int m = 0; m < M; ++m) {
            REAL u = means[(long)m * D + d];
            // a block without a finite cost has share 0 and a mean of no meaning (NaN, say): 0 * NaN would
            // spoil the blend, so it is left out, as the host's combine leaves it out
            if (a[m] > 0.0f) b += a[m] * (float)u;
            r_means[(long)(1 + m) * D + d] = u;
            r_means[(long)(S + 1 + m) * D + d] = u;
        }
        blend[d] = (REAL)b;
        r_means[d] = (REAL)b;
        r_means[(long)S * D + d] = (REAL)b;
    }
}
