"""``casadi`` backend: CasADi's own evaluation — the reference, and the fallback when there is no compiler.

Map: ``fn.map(N)``. Rollout: a single-sample CasADi Function built by looping ``step`` over T symbolically,

    rollout(x0[nx], U[nu x T], p[np], u_lo[nu], u_hi[nu]) -> (cost[1], U_used[nu x T], X[nx x T])

(``U`` = u_mean[group] + eps before clipping; ``X[:, t]`` is the state after step t), then ``.map(K)``. The
clip is compare-and-select like the compiled kernels, so a NaN input propagates the same way (a NaN bound
is applied to ``U`` before the call: CasADi would simplify a symbolic ``lo != lo`` away). CasADi
always computes in float64; with ``dtype="float32"`` the rollout's inputs are rounded to float32 first (as
the compiled float32 kernels see them) and the results cast, while a map keeps float64 inputs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from codegen.arrays import RolloutArgs, RolloutResult
from codegen.emit import as_sx_function, signature
from codegen.evaluator import MapBase, RolloutBase
from codegen.kernels import check_step_signature


def rollout_function(step_fn: Any, horizon: int) -> Any:
    """The single-sample rollout ``casadi.Function`` described in the module docstring (SX)."""
    import casadi as ca

    step_fn = as_sx_function(step_fn)
    nx, nu, n_p = check_step_signature(signature(step_fn))
    x0 = ca.SX.sym("x0", nx)
    u = ca.SX.sym("U", nu, horizon)
    p = ca.SX.sym("p", n_p)
    lo = ca.SX.sym("u_lo", nu)
    hi = ca.SX.sym("u_hi", nu)
    x, total, used, states = x0, 0, [], []
    for t in range(horizon):
        v = u[:, t]
        # NaN-propagating clip (fmin/fmax would drop a NaN): both tests are false for NaN, v passes.
        v = ca.if_else(v < lo, lo, ca.if_else(v > hi, hi, v))
        x, c = step_fn(x, v, t, p)
        total += c
        used.append(v)
        states.append(x)
    return ca.Function(
        f"{step_fn.name()}_rollout",
        [x0, u, p, lo, hi],
        [total, ca.hcat(used), ca.hcat(states)],
        ["x0", "U", "p", "u_lo", "u_hi"],
        ["cost", "U_used", "X"],
    )


class CasadiRollout(RolloutBase):
    """Rollout evaluator using CasADi (same call and result as the compiled backends).

    Args:
        step_fn: the step ``casadi.Function``.
        horizon: T.
        dtype: precision of the returned arrays (computation is float64).
        parallelization: ``Function.map`` mode, ``"serial"`` or ``"thread"``.
        threads: worker threads for ``"thread"`` (None: all cores).
    """

    backend = "casadi"

    def __init__(
        self,
        step_fn: Any,
        horizon: int,
        dtype: str = "float64",
        parallelization: str = "serial",
        threads: int | None = None,
    ):
        import os

        self.function = rollout_function(step_fn, horizon)
        self.nx, self.nu, self.np = check_step_signature(signature(as_sx_function(step_fn)))
        self.horizon, self.dtype = int(horizon), dtype
        self.parallelization, self.threads = parallelization, threads or os.cpu_count() or 1
        self._mapped: dict[int, Any] = {}

    def mapped(self, samples: int) -> Any:
        """``rollout.map(samples)`` (built once per sample count)."""
        if samples not in self._mapped:
            if self.parallelization == "serial":
                self._mapped[samples] = self.function.map(samples)
            else:
                self._mapped[samples] = self.function.map(samples, self.parallelization, self.threads)
        return self._mapped[samples]

    def pack(self, a: Any) -> list[np.ndarray]:
        """Validated ``RolloutArgs`` → the mapped function's float64 inputs."""
        k, t, nu = a.samples, self.horizon, self.nu
        # U[i, j*T + t] = u_mean[group[j], t, i] + eps[t, i, j]: the mapped function stacks samples by column.
        raw = a.u_mean.astype(np.float64)[a.group] + a.eps.astype(np.float64).transpose(2, 0, 1)
        u = raw.transpose(2, 0, 1).reshape(nu, k * t)
        # CasADi simplifies `lo != lo` to 0, so the symbolic clip cannot see a NaN bound: apply it here.
        u[np.isnan(a.u_lo) | np.isnan(a.u_hi)] = np.nan
        p = a.p.astype(np.float64)[a.group].T
        return [a.x0.astype(np.float64), u, p, a.u_lo.astype(np.float64), a.u_hi.astype(np.float64)]

    def _run(self, a: RolloutArgs, res: RolloutResult, **launch: Any) -> None:
        k, t = a.samples, self.horizon
        cost, used, states = self.mapped(k)(*self.pack(a))
        res.cost[:] = np.asarray(cost).reshape(k)
        if res.u_used is not None:
            res.u_used[:] = np.asarray(used).reshape(self.nu, k, t).transpose(2, 0, 1)
        if res.traj is not None:
            res.traj[0] = a.x0[:, None]
            res.traj[1:] = np.asarray(states).reshape(self.nx, k, t).transpose(2, 0, 1)


class CasadiMap(MapBase):
    """Batched evaluation with ``fn.map(N)`` (same call and result as ``codegen.backend_c.CMap``)."""

    backend = "casadi"

    def __init__(self, fn: Any, dtype: str = "float64"):
        self.function = fn
        self.signature = signature(fn)
        self.dtype = dtype
        self._mapped: dict[int, Any] = {}

    input_dtype = "float64"  # CasADi computes in float64 whatever the output dtype

    def _run(self, n: int, flat: list[Any], bufs: list[Any]) -> None:
        import casadi as ca

        if n not in self._mapped:
            self._mapped[n] = self.function.map(n)
        args = []
        for io, a in zip(self.signature.inputs, flat, strict=True):
            # (N, numel) -> nrow x (N*ncol): map stacks the samples' columns side by side.
            dense = a.reshape(n, io.ncol, io.nrow).transpose(2, 0, 1).reshape(io.nrow, n * io.ncol)
            args.append(ca.DM(dense))
        res = self._mapped[n](*args)
        res = res if isinstance(res, (list, tuple)) else [res]
        for io, r, b in zip(self.signature.outputs, res, bufs, strict=True):
            dense = np.asarray(ca.densify(r)).reshape(io.nrow, n, io.ncol)
            b[:] = dense.transpose(1, 2, 0).reshape(n, io.numel)
