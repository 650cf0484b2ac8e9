// GPU twin of sampling.c (same layout and mapping; see there). REAL is defined by the loader.
// CUDA's normcdfinvf gives Phi^-1 directly; the uniform keeps the same 23-bit grid as on the CPU.

__device__ __forceinline__ float std_normal_from_bits(unsigned int bits) {
    float u = ((float)(bits >> 9) + 0.5f) * (1.0f / 8388608.0f);
    return normcdfinvf(u);
}

__device__ __forceinline__ unsigned int hash32(unsigned int x) {
    x ^= x >> 16; x *= 0x7feb352dU;
    x ^= x >> 15; x *= 0x846ca68bU;
    x ^= x >> 16;
    return x;
}

// grid: (ceil(n / blockDim.x), dim)
extern "C" __global__ void sobol_normal(const unsigned int *__restrict__ base, int n_base, int dim, int nu, int n,
                                        const unsigned int *__restrict__ shift, const REAL *__restrict__ sigma,
                                        REAL *__restrict__ out, int ld, int col0) {
    int j = blockIdx.x * blockDim.x + threadIdx.x;
    int d = blockIdx.y;
    if (j >= n || d >= dim) return;
    float z = std_normal_from_bits(base[(long)d * n_base + j] ^ shift[d]);
    out[(long)d * ld + col0 + j] = (REAL)((float)sigma[d % nu] * z);
}

// The seed is read from device memory: the host stages each call's seed with the rest of a step's upload,
// so a captured CUDA graph replays the same launch with a new seed.
extern "C" __global__ void hash_normal(const unsigned int *__restrict__ seed, int dim, int nu, int n,
                                       const REAL *__restrict__ sigma, REAL *__restrict__ out, int ld, int col0) {
    int j = blockIdx.x * blockDim.x + threadIdx.x;
    int d = blockIdx.y;
    if (j >= n || d >= dim) return;
    unsigned int key = hash32(seed[0] ^ 0x9e3779b9U);
    float z = std_normal_from_bits(hash32(key ^ hash32((unsigned int)d * (unsigned int)ld + (unsigned int)(col0 + j))));
    out[(long)d * ld + col0 + j] = (REAL)((float)sigma[d % nu] * z);
}
