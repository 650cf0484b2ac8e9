"""MPPI importance weights (the paper's eq. 1), their split into modes, the temperature, and the ESS.

    w_k = exp(-(S_k - rho) / lambda) / eta,   rho = min_k S_k,   eta = sum_k exp(-(S_k - rho) / lambda)

Subtracting rho makes the largest weight exp(0) = 1 before normalisation, so nothing overflows whatever the
cost scale. Non-finite costs (a NaN or inf rollout) get weight zero; if every cost is non-finite there are
no weights (`None`) and the caller must fall back.

**Modes.** With the samples split into mode blocks m (each sample scored by its own mode's cost), one
softmax over all K samples equals a two-level one: inside block m the weights w^m_k use the block's own
rho_m and normaliser eta_m, and the block's share of the total weight is

    a_m = eta_m exp(-(rho_m - rho) / lambda) / sum_j eta_j exp(-(rho_j - rho) / lambda),  rho = min_m rho_m

so w_k = a_m w^m_k and sum_k w_k u_k = sum_m a_m ubar_m with ubar_m = sum_k w^m_k u_k the block's weighted
mean. `block_stats` gives (w^m, rho_m, log eta_m, ESS_m) and `mode_shares` the a_m, computed in log space.
The ESS over all samples is 1 / sum_m a_m^2 / ESS_m.

**Temperature** (`temperature`): "fixed" uses lambda as set; "spread" scales it with the cost spread of the
best samples, lambda = max(lambda_0, c (S_(n) - rho)) with S_(n) the n-th smallest cost,
n = ceil(elite_fraction K) (docs/controllers.md has the measurement behind the choice).
Works on numpy and CuPy arrays alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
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
    stats = block_stats(costs, lam)
    return (None, float("nan")) if stats is None else (stats[0], stats[1])


def block_stats(costs: Any, lam: float) -> tuple[Any, float, float, float] | None:
    """(weights (n,) summing to 1, rho, log eta, ESS) of one block of costs (n,); None if none is finite."""
    if not lam > 0:
        raise ValueError(f"lambda = {lam}: must be > 0")
    xp = _xp(costs)
    finite = xp.isfinite(costs)
    if not bool(finite.any()):
        return None
    # in float64 whatever the costs' dtype: a float32 array would turn a tiny lambda into 0 (NEP 50)
    safe = xp.where(finite, costs, xp.inf).astype(xp.float64)
    rho = float(safe.min())
    z = safe - rho
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # the best sample weighs 1 at any lambda (0 / lambda -> 0, also for a tiny or infinite one); a
        # non-finite sample 0 (also at lambda = inf, where inf / inf would be NaN)
        w = xp.where(finite, xp.where(z > 0, xp.exp(-z / lam), 1.0), 0.0)
    eta = float(w.sum())
    w = w / eta
    return w, rho, math.log(eta), effective_sample_size(w)


def mode_shares(rho: np.ndarray, log_eta: np.ndarray, lam: float) -> np.ndarray:
    """Each block's share a_m (M,) of the total weight (module docstring); a non-finite rho_m gets 0."""
    rho, log_eta = np.asarray(rho, float), np.asarray(log_eta, float)
    ok = np.isfinite(rho)
    if not ok.any():
        raise ValueError("no block has a finite cost")
    log_a = np.where(ok, log_eta - (rho - rho[ok].min()) / lam, -np.inf)
    a = np.exp(log_a - log_a[ok].max())
    return a / a.sum()


def overall_ess(shares: np.ndarray, block_ess: np.ndarray) -> float:
    """ESS over all samples, 1 / sum_m a_m^2 / ESS_m (blocks with share 0 do not count)."""
    shares, block_ess = np.asarray(shares, float), np.asarray(block_ess, float)
    used = shares > 0
    return float(1.0 / np.sum(shares[used] ** 2 / block_ess[used]))


def effective_sample_size(weights: Any) -> float:
    """ESS = 1 / sum w_k^2 for normalised weights: 1 (one sample carries all) ... K (uniform)."""
    return float(1.0 / (weights * weights).sum())


def temperature(costs: Any, rule: str, value: float, elite_fraction: float = 0.01,
                scale: float = 1.0) -> float:
    """lambda for this step's costs (K,) under `rule` ("fixed" or "spread", module docstring)."""
    if rule == "fixed":
        return float(value)
    if rule != "spread":
        raise ValueError(f"temperature rule {rule!r}: must be 'fixed' or 'spread'")
    xp = _xp(costs)
    finite = costs[xp.isfinite(costs)]
    if finite.size == 0:
        return float(value)
    n = min(max(int(math.ceil(elite_fraction * costs.shape[0])), 2), int(finite.size))
    part = xp.partition(finite, n - 1)
    spread = float(part[n - 1] - part[:n].min())
    return max(value, scale * spread)


@dataclass(frozen=True)
class TemperatureRule:
    """A `temperature` rule with its values, callable on a step's costs (K,) -> lambda; the GPU step
    evaluates the same rule on the device (`mmppi/kernels/step.cu`, `temperature_spread`)."""

    rule: str
    value: float
    elite_fraction: float = 0.01
    scale: float = 1.0

    def __call__(self, costs: Any) -> float:
        return temperature(costs, self.rule, self.value, self.elite_fraction, self.scale)

    def n_elite(self, samples: int) -> int:
        """n of S_(n) before it is capped at the number of finite costs."""
        return max(int(math.ceil(self.elite_fraction * samples)), 2)


def _xp(a: Any) -> Any:
    if isinstance(a, np.ndarray):
        return np
    import cupy as cp  # only reached with a CuPy array

    return cp


class CpuModeWeights:
    """All blocks' weights, rho, log eta, ESS and weighted means in one C call (`mmppi/kernels/weights.c`);
    same definitions as `block_stats` and `GpuModeWeights`, accumulated in double. The GPU kernels
    (weights.cu, step.cu) accumulate in float whatever the dtype: with float64 costs they agree to about
    1e-3 relative, and a finite cost above FLT_MAX counts as infinite there."""

    def __init__(self, dtype: str = "float32") -> None:
        import ctypes

        from codegen.build import build_shared_library

        real = "float" if dtype == "float32" else "double"
        source = f"#define REAL {real}\n" + (Path(__file__).with_name("kernels") / "weights.c").read_text()
        self._lib = ctypes.CDLL(str(build_shared_library(source, f"mmppi_weights_{dtype}")))
        p = ctypes.c_void_p
        self._fn = self._lib.mode_weights
        self._fn.argtypes = [p, p, ctypes.c_int, ctypes.c_double, p, ctypes.c_int, ctypes.c_long,
                             p, p, p, p, p]
        self._fn.restype = None
        self.dtype = dtype
        self._starts: dict[tuple[int, ...], np.ndarray] = {}
        self._buffers: dict[tuple[int, int, int], tuple[np.ndarray, ...]] = {}

    def __call__(self, costs: np.ndarray, counts: list[int], lam: float, u_flat: np.ndarray):
        """(w (K,), rho (M,), log eta (M,), ess (M,), means (M, D)) for costs (K,) and inputs u_flat (D, K).

        The returned arrays are reused by the next call with the same shapes: copy what must outlive it.
        """
        if not lam > 0:
            raise ValueError(f"lambda = {lam}: must be > 0")
        key = tuple(counts)
        if key not in self._starts:
            self._starts[key] = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        start, m = self._starts[key], len(counts)
        costs = np.ascontiguousarray(costs, dtype=self.dtype)
        u_flat = np.ascontiguousarray(u_flat, dtype=self.dtype)
        d, k = u_flat.shape
        if costs.shape != (k,) or int(start[-1]) != k:
            raise ValueError(f"costs {costs.shape} and counts {counts} must both cover the K = {k} "
                             "columns of u")
        shape = (m, d, k)
        if shape not in self._buffers:
            self._buffers[shape] = (np.empty(k, self.dtype), np.empty(m), np.empty(m), np.empty(m),
                                    np.empty((m, d), self.dtype))
        w, rho, eta, ess, means = self._buffers[shape]
        self._fn(costs.ctypes.data, start.ctypes.data, m, 1.0 / lam, u_flat.ctypes.data, d, k, w.ctypes.data,
                 rho.ctypes.data, eta.ctypes.data, ess.ctypes.data, means.ctypes.data)
        with np.errstate(divide="ignore"):
            log_eta = np.log(eta)
        return w, rho, log_eta, ess, means


class GpuModeWeights:
    """All blocks' weights, rho, log eta, ESS and weighted means on the GPU in two launches and one copy.

    `mmppi/kernels/weights.cu`; same definitions as `block_stats`.
    """

    def __init__(self, dtype: str = "float32") -> None:
        import cupy as cp

        self.cp, self.dtype = cp, dtype
        real = "float" if dtype == "float32" else "double"
        from codegen.backend_cuda import load_module

        source = f"#define REAL {real}\n" + (Path(__file__).with_name("kernels") / "weights.cu").read_text()
        # mode_weights_at (lambda in device memory) serves the captured-graph step (mmppi.device_step)
        self._weights, self.weights_at, self.weighted_means = load_module(
            source, ("mode_weights", "mode_weights_at", "weighted_means"), f"mmppi_weights_{dtype}")
        self._starts: dict[tuple[int, ...], Any] = {}

    def __call__(self, costs: Any, counts: list[int], lam: float, u_flat: Any):
        """(w (K,) device, rho (M,), log eta (M,), ess (M,) host, means (M, D) device) for u_flat (D, K)."""
        cp = self.cp
        key = tuple(counts)
        if key not in self._starts:
            self._starts[key] = cp.asarray(np.concatenate([[0], np.cumsum(counts)]).astype(np.int32))
        start, m = self._starts[key], len(counts)
        k, d = costs.shape[0], u_flat.shape[0]
        w = cp.empty(k, dtype=self.dtype)
        stats = cp.empty(3 * m, dtype=self.dtype)
        means = cp.empty((m, d), dtype=self.dtype)
        self._weights((m,), (256,), (costs, start, np.float32(1.0 / lam), w, stats[:m], stats[m:2 * m],
                                     stats[2 * m:]))
        self.weighted_means((m, d), (256,), (u_flat, np.int32(k), start, w, means))
        host = cp.asnumpy(stats).astype(float)  # the one synchronisation of the weighting
        with np.errstate(divide="ignore"):
            log_eta = np.log(host[2 * m:])
        return w, host[:m], log_eta, host[m:2 * m], means
