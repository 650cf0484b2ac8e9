"""What every batched evaluator is (`RolloutEvaluator`, `MapEvaluator`) and the base classes that do their
shared work -- argument checks and output buffers -- so that a backend only launches its kernel.

The three backends (``c``, ``cuda``, ``casadi``) subclass `RolloutBase` and `MapBase` and implement
``_run``; argument errors are therefore the same ``ValueError`` on every backend (``codegen.arrays``).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from codegen.arrays import (
    RolloutArgs,
    RolloutResult,
    check_groups_host,
    check_map_args,
    check_rollout_args,
    map_outputs,
    rollout_out,
    shape_outputs,
)
from codegen.emit import Signature


@runtime_checkable
class RolloutEvaluator(Protocol):
    """K rollouts of T steps of a step function, one call (layouts in ``codegen.kernels``).

    ``ev(x0 (nx,), u_mean (M, T, nu), eps (T, nu, K), group (K,), p (M, np), u_lo (nu,), u_hi (nu,),
    want_u, want_traj, out) -> RolloutResult``: sample j applies clip(u_mean[group[j]] + eps[..., j])
    under parameter row p[group[j]]. Arrays are numpy (``c``, ``casadi``) or CuPy (``cuda``).
    """

    backend: str
    dtype: str
    horizon: int
    nx: int
    nu: int
    np: int

    def alloc(self, samples: int, want_u: bool = False, want_traj: bool = False) -> RolloutResult: ...

    def __call__(
        self,
        x0: Any,
        u_mean: Any,
        eps: Any,
        group: Any,
        p: Any,
        u_lo: Any,
        u_hi: Any,
        want_u: bool = False,
        want_traj: bool = False,
        out: RolloutResult | None = None,
    ) -> RolloutResult: ...


@runtime_checkable
class MapEvaluator(Protocol):
    """A function evaluated over a leading batch dimension: ``ev(*inputs (N, ...), out=None) -> tuple``."""

    backend: str
    dtype: str
    signature: Signature

    def __call__(self, *inputs: Any, out: list[Any] | None = None) -> tuple[Any, ...]: ...


class RolloutBase:
    """Shared part of the rollout backends: checks, output buffers, the empty batch; ``_run`` computes.

    Subclasses set ``backend``, ``xp`` (numpy or cupy), ``dtype``, ``horizon``, ``nx``, ``nu``, ``np`` and
    ``check_groups`` (False where checking the group indices would need a device-to-host copy).
    """

    backend = "base"
    xp: Any = np
    check_groups = True
    dtype: str
    horizon: int
    nx: int
    nu: int
    np: int

    def alloc(self, samples: int, want_u: bool = False, want_traj: bool = False) -> RolloutResult:
        """Output buffers for ``samples`` samples, to pass as ``out=`` on every call."""
        return rollout_out(
            self.xp, None, self.dtype, self.nx, self.nu, self.horizon, samples, want_u, want_traj
        )

    def __call__(
        self,
        x0: Any,
        u_mean: Any,
        eps: Any,
        group: Any,
        p: Any,
        u_lo: Any,
        u_hi: Any,
        want_u: bool = False,
        want_traj: bool = False,
        out: RolloutResult | None = None,
        **launch: Any,
    ) -> RolloutResult:
        """Roll out K samples; shapes as in ``codegen.kernels``. Returns ``out`` (filled) or new arrays."""
        a = check_rollout_args(
            self.xp,
            self.dtype,
            self.nx,
            self.nu,
            self.np,
            self.horizon,
            x0,
            u_mean,
            eps,
            group,
            p,
            u_lo,
            u_hi,
        )
        if self.check_groups:
            check_groups_host(a.group, a.groups)
        res = rollout_out(
            self.xp, out, self.dtype, self.nx, self.nu, self.horizon, a.samples, want_u, want_traj
        )
        if a.samples:
            self._run(a, res, **launch)
        return res

    def _run(self, a: RolloutArgs, res: RolloutResult, **launch: Any) -> None:  # pragma: no cover
        raise NotImplementedError


class MapBase:
    """Shared part of the map backends: checks, output buffers, shaping; ``_run`` computes.

    ``input_dtype``: the precision inputs are cast to (the evaluator's, or float64 for CasADi).
    """

    backend = "base"
    xp: Any = np
    dtype: str
    signature: Signature

    input_dtype: str | None = None

    def __call__(self, *inputs: Any, out: list[Any] | None = None) -> tuple[Any, ...]:
        """Evaluate on inputs of shape (N, *input_shape); return outputs of shape (N, *output_shape)."""
        n, flat = check_map_args(self.xp, self.signature, self.input_dtype or self.dtype, inputs)
        bufs = map_outputs(self.xp, self.signature, self.dtype, n, out)
        if n:
            self._run(n, flat, bufs)
        return shape_outputs(self.signature, bufs)

    def _run(self, n: int, flat: list[Any], bufs: list[Any]) -> None:  # pragma: no cover
        raise NotImplementedError
