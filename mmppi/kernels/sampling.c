/* Gaussian perturbations for MPPI, written straight into the rollout's (T*nu, K) sample-contiguous layout.
 *
 * Hand-written (not generated). REAL is float or double, defined by the loader before this text.
 *
 *  - sobol_normal: randomised quasi-Monte Carlo. `base` holds the integer digits of a scrambled Sobol
 *    sequence (dimension-major, D x n_base, from scipy.stats.qmc.Sobol); each call XORs a fresh random
 *    digital shift per dimension (a valid re-randomisation: every point stays uniform, the net structure
 *    is kept), keeps the top 23 bits so u = (m + 1/2) / 2^23 lies in [2^-24, 1 - 2^-24] (|z| <= 5.3),
 *    and maps u to a standard normal with Giles' single-precision erfinv approximation.
 *  - hash_normal: pseudo-random baseline. A counter-based 32-bit integer hash of (seed, index) gives the
 *    uniform, mapped the same way (inverse-transform sampling): no state, vectorisable, reproducible.
 *
 * M. Giles, "Approximating the erfinv function", GPU Computing Gems Jade Edition, 2011 (coefficients of
 * the single-precision version; max relative error ~ 3.7e-7 over the range used here).
 */
#include <stdint.h>
#include <math.h>

/* glibc declares libmvec's vector logf only under __FAST_MATH__; declare it so the sample loops vectorise
 * (built with -fno-math-errno, so the call is pure). */
__attribute__((simd("notinbranch"), const, nothrow)) float logf(float);

static inline float std_normal_from_bits(uint32_t bits) {
    /* u = (m + 0.5) / 2^23 with m the top 23 bits; x = 2u - 1 and (1-x)(1+x) = 4u(1-u) are exact in float */
    float u = ((float)(bits >> 9) + 0.5f) * (1.0f / 8388608.0f);
    float x = 2.0f * u - 1.0f;
    float w = -logf(4.0f * u * (1.0f - u));
    float p;
    if (w < 5.0f) {
        w = w - 2.5f;
        p = 2.81022636e-08f;
        p = 3.43273939e-07f + p * w;
        p = -3.5233877e-06f + p * w;
        p = -4.39150654e-06f + p * w;
        p = 0.00021858087f + p * w;
        p = -0.00125372503f + p * w;
        p = -0.00417768164f + p * w;
        p = 0.246640727f + p * w;
        p = 1.50140941f + p * w;
    } else {
        w = sqrtf(w) - 3.0f;
        p = -0.000200214257f;
        p = 0.000100950558f + p * w;
        p = 0.00134934322f + p * w;
        p = -0.00367342844f + p * w;
        p = 0.00573950773f + p * w;
        p = -0.0076224613f + p * w;
        p = 0.00943887047f + p * w;
        p = 1.00167406f + p * w;
        p = 2.83297682f + p * w;
    }
    return 1.41421356237f * p * x;  /* Phi^-1(u) = sqrt(2) erfinv(2u - 1) */
}

static inline uint32_t hash32(uint32_t x) {
    /* "lowbias32" integer hash (C. Wellons, 2018): full avalanche, 32-bit multiplies only */
    x ^= x >> 16; x *= 0x7feb352dU;
    x ^= x >> 15; x *= 0x846ca68bU;
    x ^= x >> 16;
    return x;
}

/* out[d * ld + col0 + j] = sigma[d % nu] * z(base[d * n_base + j] ^ shift[d]),  d < D, j < n */
void sobol_normal(const uint32_t *restrict base, int n_base, int dim, int nu, int n,
                  const uint32_t *restrict shift, const REAL *restrict sigma,
                  REAL *restrict out, int ld, int col0) {
    #pragma omp parallel for schedule(static)
    for (int d = 0; d < dim; ++d) {
        const uint32_t *row = base + (long)d * n_base;
        const uint32_t s = shift[d];
        const float sd = (float)sigma[d % nu];
        REAL *dst = out + (long)d * ld + col0;
        #pragma omp simd
        for (int j = 0; j < n; ++j) dst[j] = (REAL)(sd * std_normal_from_bits(row[j] ^ s));
    }
}

/* All blocks in one call: block g has counts[g] columns starting where block g-1 ended, and its own shift
 * row shifts[g * dim .. (g + 1) * dim). */
void sobol_normal_blocks(const uint32_t *restrict base, int n_base, int dim, int nu, int groups,
                         const int *restrict counts, const uint32_t *restrict shifts,
                         const REAL *restrict sigma, REAL *restrict out, int ld) {
    #pragma omp parallel for schedule(static)
    for (int d = 0; d < dim; ++d) {
        const uint32_t *row = base + (long)d * n_base;
        const float sd = (float)sigma[d % nu];
        int col0 = 0;
        for (int g = 0; g < groups; ++g) {
            const uint32_t s = shifts[(long)g * dim + d];
            const int n = counts[g];
            REAL *dst = out + (long)d * ld + col0;
            #pragma omp simd
            for (int j = 0; j < n; ++j) dst[j] = (REAL)(sd * std_normal_from_bits(row[j] ^ s));
            col0 += n;
        }
    }
}

/* out[d * ld + col0 + j] = sigma[d % nu] * z(hash(seed, d * n + j)),  d < D, j < n */
void hash_normal(uint32_t seed, int dim, int nu, int n, const REAL *restrict sigma,
                 REAL *restrict out, int ld, int col0) {
    const uint32_t key = hash32(seed ^ 0x9e3779b9U);
    #pragma omp parallel for schedule(static)
    for (int d = 0; d < dim; ++d) {
        const float sd = (float)sigma[d % nu];
        REAL *dst = out + (long)d * ld + col0;
        const uint32_t off = (uint32_t)d * (uint32_t)ld + (uint32_t)col0;
        #pragma omp simd
        for (int j = 0; j < n; ++j) dst[j] = (REAL)(sd * std_normal_from_bits(hash32(key ^ hash32(off + (uint32_t)j))));
    }
}
