"""MPPI importance weights (the paper's eq. 1) and the effective sample size.

    w_k = exp(-(S_k - rho) / lambda) / eta,   rho = min_k S_k,   eta = sum_k exp(-(S_k - rho) / lambda)

Subtracting rho makes the largest weight exp(0) = 1 before normalisation, so nothing overflows whatever the
cost scale. Non-finite costs (a NaN or inf rollout) get weight zero; if every cost is non-finite there are
no weights (`None`) and the caller must fall back. Works on numpy and CuPy arrays alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def importance_weights(costs: Any, lam: float) -> tuple[Any, float] | tuple[None, float]:
    """(weights (K,) summing to 1, rho) for costs (K,); (None, nan) when no cost is finite.

    Args:
        costs: (K,) total rollout costs (numpy or CuPy).
        lam: temperature lambda > 0 (same unit as the cost). lambda -> 0: all weight on the best sample;
            lambda -> inf: uniform over the finite samples.
    """
    if not lam > 0:
        raise ValueError(f"lambda = {lam}: must be > 0")
    xp = _xp(costs)
    finite = xp.isfinite(costs)
    if not bool(finite.any()):
        return None, float("nan")
    safe = xp.where(finite, costs, xp.inf)
    rho = safe.min()
    w = xp.exp(-(safe - rho) / lam)  # exp(-inf) = 0 for the non-finite samples
    return w / w.sum(), float(rho)


def effective_sample_size(weights: Any) -> float:
    """ESS = 1 / sum w_k^2 for normalised weights: 1 (one sample carries all) ... K (uniform)."""
    return float(1.0 / (weights * weights).sum())


def _xp(a: Any) -> Any:
    if isinstance(a, np.ndarray):
        return np
    import cupy as cp  # only reached with a CuPy array

    return cp


class GpuModeWeights:
    """All modes' weights, rho, ESS and weighted means on the GPU in two kernel launches and one copy.

    `mmppi/kernels/weights.cu`; same definitions as `importance_weights` / `effective_sample_size`.
    """

    def __init__(self, dtype: str = "float32") -> None:
        import cupy as cp

        self.cp, self.dtype = cp, dtype
        real = "float" if dtype == "float32" else "double"
        source = f"#define REAL {real}\n" + (Path(__file__).with_name("kernels") / "weights.cu").read_text()
        module = cp.RawModule(code=source, options=("-std=c++17",))
        self._weights = module.get_function("mode_weights")
        self._means = module.get_function("weighted_means")
        self._starts: dict[tuple[int, ...], Any] = {}

    def __call__(self, costs: Any, counts: list[int], lam: float, u_flat: Any):
        """(w (K,) device, rho (M,) host, ess (M,) host, means (M, D) device) for u_flat (D, K)."""
        cp = self.cp
        key = tuple(counts)
        if key not in self._starts:
            self._starts[key] = cp.asarray(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32))
        start, m = self._starts[key], len(counts)
        k, d = costs.shape[0], u_flat.shape[0]
        w = cp.empty(k, dtype=self.dtype)
        stats = cp.empty(2 * m, dtype=self.dtype)
        means = cp.empty((m, d), dtype=self.dtype)
        self._weights((m,), (256,), (costs, start, np.float32(1.0 / lam), w, stats[:m], stats[m:]))
        self._means((m, d), (256,), (u_flat, np.int32(k), start, w, means))
        host = cp.asnumpy(stats).astype(float)  # the one synchronisation of the weighting
        return w, host[:m], host[m:], means
