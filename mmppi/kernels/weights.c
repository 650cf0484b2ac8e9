/* Importance weights and weighted means of all mode blocks in one call (the CPU path of mmppi.weights;
 * weights.cu is the GPU one). REAL is defined by the loader. Samples of block m are
 * cost[start[m] .. start[m+1]); u is (D, K), sample-contiguous.
 *
 * Per block: rho = min of the finite costs (inf when none), w_j = exp(-(S_j - rho) lambda^-1) / eta
 * (0 for non-finite costs), eta = sum of the unnormalised weights, ess = 1 / sum w^2 (NaN when no weight),
 * mean[m, d] = sum_j w_j u[d, j]. Accumulated in double whatever REAL is.
 */
#include <math.h>

void mode_weights(const REAL *restrict cost, const int *restrict start, int m_blocks, double inv_lambda,
                  const REAL *restrict u, int dim, long k_total, REAL *restrict w, double *restrict rho_out,
                  double *restrict eta_out, double *restrict ess_out, REAL *restrict mean_out) {
    for (int m = 0; m < m_blocks; ++m) {
        const int s = start[m], e = start[m + 1];
        double rho = INFINITY;
        #pragma omp simd reduction(min:rho)
        for (int j = s; j < e; ++j) {
            double c = isfinite(cost[j]) ? (double)cost[j] : INFINITY;
            rho = c < rho ? c : rho;
        }
        double eta = 0.0;
        #pragma omp simd reduction(+:eta)
        for (int j = s; j < e; ++j) {
            const double z = (double)cost[j] - rho;
            /* z > 0 test: the best sample weighs 1 even when inv_lambda is inf (0 * inf would be NaN), as in
             * weights.cu */
            double wj = (isfinite(cost[j]) && isfinite(rho)) ? (z > 0.0 ? exp(-z * inv_lambda) : 1.0) : 0.0;
            w[j] = (REAL)wj;
            eta += wj;
        }
        double sq = 0.0;
        const double inv_eta = eta > 0.0 ? 1.0 / eta : 0.0;
        #pragma omp simd reduction(+:sq)
        for (int j = s; j < e; ++j) {
            double wj = (double)w[j] * inv_eta;
            w[j] = (REAL)wj;
            sq += wj * wj;
        }
        rho_out[m] = rho;
        eta_out[m] = eta;
        ess_out[m] = sq > 0.0 ? 1.0 / sq : NAN;
        #pragma omp parallel for schedule(static) if (dim * (long)(e - s) > 100000)
        for (int d = 0; d < dim; ++d) {
            const REAL *row = u + (long)d * k_total;
            double acc = 0.0;
            #pragma omp simd reduction(+:acc)
            for (int j = s; j < e; ++j) acc += (double)row[j] * (double)w[j];
            mean_out[(long)m * dim + d] = (REAL)acc;
        }
    }
}
