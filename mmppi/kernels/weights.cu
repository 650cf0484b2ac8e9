// Importance weights and weighted means of all modes in two launches (the GPU path of mmppi.weights).
// REAL is defined by the loader. Samples of mode m are cost[start[m] .. start[m+1]).

#define NTHREADS 256

__device__ __forceinline__ float block_reduce(float v, float *red, bool take_min) {
    red[threadIdx.x] = v;
    __syncthreads();
    for (int s = blockDim.x / 2; s > 0; s >>= 1) {
        if (threadIdx.x < s) {
            float o = red[threadIdx.x + s];
            red[threadIdx.x] = take_min ? fminf(red[threadIdx.x], o) : red[threadIdx.x] + o;
        }
        __syncthreads();
    }
    float r = red[0];
    __syncthreads();
    return r;
}

// grid (M), block NTHREADS. w_j = exp(-(S_j - rho) / lambda) / eta over the finite costs of the mode,
// 0 for non-finite ones; rho_out[m] = rho (inf when no cost is finite), ess_out[m] = 1 / sum w^2,
// eta_out[m] = eta = sum_j exp(-(S_j - rho) / lambda) (the mode's share of the total weight needs it).
__device__ void mode_weights_body(const REAL *__restrict__ cost, const int *__restrict__ start,
                                  float inv_lambda, REAL *__restrict__ w, REAL *__restrict__ rho_out,
                                  REAL *__restrict__ ess_out, REAL *__restrict__ eta_out) {
    __shared__ float red[NTHREADS];
    const float inf = __int_as_float(0x7f800000);
    const int m = blockIdx.x, s = start[m], e = start[m + 1];
    float mn = inf;
    for (int j = s + threadIdx.x; j < e; j += blockDim.x) {
        float c = (float)cost[j];
        if (isfinite(c)) mn = fminf(mn, c);
    }
    const float rho = block_reduce(mn, red, true);
    float sum = 0.0f;
    for (int j = s + threadIdx.x; j < e; j += blockDim.x) {
        float c = (float)cost[j];
        // z > 0 only: at the minimum 0 * inv_lambda would be NaN where a tiny lambda made inv_lambda inf
        const float z = c - rho;
        float wj = (isfinite(c) && isfinite(rho)) ? (z > 0.0f ? expf(-z * inv_lambda) : 1.0f) : 0.0f;
        w[j] = (REAL)wj;
        sum += wj;
    }
    const float total = block_reduce(sum, red, false);
    float sq = 0.0f;
    for (int j = s + threadIdx.x; j < e; j += blockDim.x) {
        float wj = total > 0.0f ? (float)w[j] / total : 0.0f;
        w[j] = (REAL)wj;
        sq += wj * wj;
    }
    const float sumsq = block_reduce(sq, red, false);
    if (threadIdx.x == 0) {
        rho_out[m] = (REAL)rho;
        eta_out[m] = (REAL)total;
        ess_out[m] = (REAL)(sumsq > 0.0f ? 1.0f / sumsq : __int_as_float(0x7fc00000));
    }
}

extern "C" __global__ void mode_weights(const REAL *__restrict__ cost, const int *__restrict__ start,
                                        float inv_lambda, REAL *__restrict__ w, REAL *__restrict__ rho_out,
                                        REAL *__restrict__ ess_out, REAL *__restrict__ eta_out) {
    mode_weights_body(cost, start, inv_lambda, w, rho_out, ess_out, eta_out);
}

// As mode_weights with lambda read from device memory (written by temperature_spread in the same stream):
// the launch of a captured CUDA graph cannot take a new scalar each step.
extern "C" __global__ void mode_weights_at(const REAL *__restrict__ cost, const int *__restrict__ start,
                                           const REAL *__restrict__ lambda, REAL *__restrict__ w,
                                           REAL *__restrict__ rho_out, REAL *__restrict__ ess_out,
                                           REAL *__restrict__ eta_out) {
    mode_weights_body(cost, start, 1.0f / (float)lambda[0], w, rho_out, ess_out, eta_out);
}

// grid (M, D), block NTHREADS: out[m, d] = sum over the samples j of mode m of u[d, j] w[j]  (u: (D, K)).
extern "C" __global__ void weighted_means(const REAL *__restrict__ u, int K, const int *__restrict__ start,
                                          const REAL *__restrict__ w, REAL *__restrict__ out) {
    __shared__ float red[NTHREADS];
    const int m = blockIdx.x, d = blockIdx.y, D = gridDim.y;
    const int s = start[m], e = start[m + 1];
    float acc = 0.0f;
    for (int j = s + threadIdx.x; j < e; j += blockDim.x) acc += (float)u[(long)d * K + j] * (float)w[j];
    const float total = block_reduce(acc, red, false);
    if (threadIdx.x == 0) out[m * D + d] = (REAL)total;
}
