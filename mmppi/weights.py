"""MPPI importance weights (the paper's eq. 1) and the effective sample size.

    w_k = exp(-(S_k - rho) / lambda) / eta,   rho = min_k S_k,   eta = sum_k exp(-(S_k - rho) / lambda)

Subtracting rho makes the largest weight exp(0) = 1 before normalisation, so nothing overflows whatever the
cost scale. Non-finite costs (a NaN or inf rollout) get weight zero; if every cost is non-finite there are
no weights (`None`) and the caller must fall back. Works on numpy and CuPy arrays alike.
"""

from __future__ import annotations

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
