"""Argument checking and result containers shared by every backend (numpy or CuPy arrays).

Every evaluator validates its arguments here, so a wrong shape or dtype raises the same ``ValueError`` (naming
the expected shape) whatever the backend. Floating-point arrays of any precision are accepted and cast to
the evaluator's dtype — a copy only when the dtype differs; pass C-contiguous arrays of the evaluator's
dtype to avoid any per-call copy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from codegen.emit import Signature


@dataclass
class RolloutResult:
    """Rollout outputs (numpy arrays for ``c``/``casadi``, CuPy arrays for ``cuda``).

    Attributes:
        cost: (K,) total cost of each sample.
        u_used: (T, nu, K) clipped inputs actually applied, or None when not asked for.
        traj: (T+1, nx, K) states, ``traj[0]`` = x0, or None when not asked for.
    """

    cost: Any
    u_used: Any = None
    traj: Any = None


def real_array(xp: Any, name: str, a: Any, shape: tuple[int | None, ...], dtype: str, what: str) -> Any:
    """``a`` as a C-contiguous ``dtype`` array of ``shape`` (None = any size); ValueError otherwise.

    Args:
        xp: array module (numpy or cupy).
        name: argument name for the message.
        shape: expected shape; ``None`` entries match any size.
        what: human-readable meaning of the axes, e.g. ``"(M, T, nu) = (groups, horizon, inputs)"``.
    """
    arr = xp.asarray(a)
    if arr.dtype.kind != "f":
        raise ValueError(f"{name}: expected a floating-point array of shape {what}, got dtype {arr.dtype}")
    _check_shape(name, arr.shape, shape, what)
    return xp.ascontiguousarray(arr, dtype=dtype)


def int_array(xp: Any, name: str, a: Any, shape: tuple[int | None, ...], what: str) -> Any:
    """``a`` as a C-contiguous int32 array of ``shape``; ValueError for non-integer dtypes or shapes."""
    arr = xp.asarray(a)
    if arr.dtype.kind not in "iu":
        raise ValueError(f"{name}: expected an integer array of shape {what}, got dtype {arr.dtype}")
    _check_shape(name, arr.shape, shape, what)
    if arr.dtype.itemsize > 4 or arr.dtype == np.uint32:  # 2**32 would wrap to 0 and pass the range check
        lo, hi = np.iinfo(np.int32).min, np.iinfo(np.int32).max
        if arr.size and (int(arr.min()) < lo or int(arr.max()) > hi):
            raise ValueError(f"{name}: entries beyond int32, range [{int(arr.min())}, {int(arr.max())}]")
    return xp.ascontiguousarray(arr, dtype=np.int32)


def _check_shape(name: str, got: tuple[int, ...], shape: tuple[int | None, ...], what: str) -> None:
    ok = len(got) == len(shape) and all(s is None or s == g for s, g in zip(shape, got, strict=False))
    if not ok:
        want = (
            "(" + ", ".join("*" if s is None else str(s) for s in shape) + (",)" if len(shape) == 1 else ")")
        )
        raise ValueError(f"{name}: expected shape {want} = {what}, got {tuple(got)}")


@dataclass(frozen=True)
class RolloutArgs:
    """Validated rollout arguments (contiguous, evaluator dtype; group int32)."""

    x0: Any
    u_mean: Any
    eps: Any
    group: Any
    p: Any
    u_lo: Any
    u_hi: Any

    @property
    def samples(self) -> int:
        return int(self.eps.shape[2])

    @property
    def groups(self) -> int:
        return int(self.u_mean.shape[0])


def check_rollout_args(
    xp: Any,
    dtype: str,
    nx: int,
    nu: int,
    n_p: int,
    horizon: int,
    x0: Any,
    u_mean: Any,
    eps: Any,
    group: Any,
    p: Any,
    u_lo: Any,
    u_hi: Any,
) -> RolloutArgs:
    """Validate and normalise rollout arguments (see ``codegen.kernels`` for the layouts)."""
    t = horizon
    x0 = real_array(xp, "x0", x0, (nx,), dtype, "(nx,) initial state")
    u_mean = real_array(xp, "u_mean", u_mean, (None, t, nu), dtype, "(M, T, nu) = (groups, horizon, inputs)")
    m = u_mean.shape[0]
    if m < 1:
        raise ValueError("u_mean: expected at least one group (M >= 1)")
    eps = real_array(xp, "eps", eps, (t, nu, None), dtype, "(T, nu, K) = (horizon, inputs, samples)")
    k = eps.shape[2]
    group = int_array(xp, "group", group, (k,), "(K,) group index of each sample")
    p = real_array(xp, "p", p, (m, n_p), dtype, "(M, np) = (groups, parameters)")
    u_lo = real_array(xp, "u_lo", u_lo, (nu,), dtype, "(nu,) lower input bounds")
    u_hi = real_array(xp, "u_hi", u_hi, (nu,), dtype, "(nu,) upper input bounds")
    if xp is np and bool((u_lo > u_hi).any()):  # on a device the check would cost a sync: host only
        raise ValueError(f"u_lo > u_hi: the lower input bounds {u_lo.tolist()} exceed the upper ones "
                         f"{u_hi.tolist()} (swapped?)")
    return RolloutArgs(x0, u_mean, eps, group, p, u_lo, u_hi)


def check_groups_host(group: np.ndarray, m: int) -> None:
    """ValueError unless every group index is in [0, m) (host arrays; the kernels index with them)."""
    if group.size and (int(group.min()) < 0 or int(group.max()) >= m):
        raise ValueError(
            f"group: every entry must be in [0, M) = [0, {m}), got range "
            f"[{int(group.min())}, {int(group.max())}]"
        )


def rollout_out(
    xp: Any,
    out: RolloutResult | None,
    dtype: str,
    nx: int,
    nu: int,
    t: int,
    k: int,
    want_u: bool,
    want_traj: bool,
) -> RolloutResult:
    """Output buffers: ``out``'s arrays after checking them, or fresh ones when ``out`` is None."""
    shapes = {
        "cost": (k,),
        "u_used": (t, nu, k) if want_u else None,
        "traj": (t + 1, nx, k) if want_traj else None,
    }
    if out is None:
        return RolloutResult(
            **{n: None if s is None else xp.empty(s, dtype=dtype) for n, s in shapes.items()}
        )
    for n, s in shapes.items():
        if s is None:
            continue
        a = getattr(out, n)
        if a is None or tuple(a.shape) != s or a.dtype != np.dtype(dtype) or not a.flags.c_contiguous \
                or not _writeable(a):
            got = None if a is None else (tuple(a.shape), str(a.dtype))
            raise ValueError(f"out.{n}: expected a C-contiguous, writeable {dtype} array of shape {s}, got "
                             f"{got}")
        if not isinstance(a, xp.ndarray):
            raise ValueError(f"out.{n}: expected a {xp.__name__} array, got {type(a).__name__}")
    return RolloutResult(out.cost, out.u_used if want_u else None, out.traj if want_traj else None)


def check_map_args(xp: Any, sig: Signature, dtype: str, inputs: tuple[Any, ...]) -> tuple[int, list[Any]]:
    """Validate batched map inputs; return (N, inputs as C-contiguous (N, numel) arrays).

    Input ``i`` may have shape ``(N, *io.shape)`` (column-major elements, as CasADi) or ``(N, numel)``.
    """
    if len(inputs) != len(sig.inputs):
        raise ValueError(
            f"{sig.name}: expected {len(sig.inputs)} inputs "
            f"{[io.name for io in sig.inputs]}, got {len(inputs)}"
        )
    n = None
    flat = []
    for io, a in zip(sig.inputs, inputs, strict=True):
        arr = xp.asarray(a)
        if arr.ndim == 1 and io.numel == 1:
            arr = arr[:, None]
        shapes = {(n if n is not None else None, *io.shape), (n if n is not None else None, io.numel)}
        what = f"(N, {', '.join(map(str, io.shape))}) (batch first)"
        if arr.dtype.kind != "f":
            raise ValueError(
                f"{io.name}: expected a floating-point array of shape {what}, got dtype {arr.dtype}"
            )
        if arr.ndim < 1 or not any(_shape_ok(arr.shape, s) for s in shapes):
            raise ValueError(f"{io.name}: expected shape {what}, got {tuple(arr.shape)}")
        n = arr.shape[0]
        if arr.ndim == 3:
            # (N, nrow, ncol) → column-major elements per sample.
            arr = arr.transpose(0, 2, 1)
        flat.append(xp.ascontiguousarray(arr.reshape(n, io.numel), dtype=dtype))
    return (n or 0), flat


def _writeable(a: Any) -> bool:
    """numpy: its writeable flag (the kernels would write into a read-only array); CuPy has none."""
    return bool(getattr(a.flags, "writeable", True))


def _shape_ok(got: tuple[int, ...], want: tuple[int | None, ...]) -> bool:
    return len(got) == len(want) and all(w is None or w == g for w, g in zip(want, got, strict=False))


def map_outputs(xp: Any, sig: Signature, dtype: str, n: int, out: Any) -> list[Any]:
    """(N, numel) output buffers: ``out`` after checking it, or fresh ones."""
    if out is None:
        return [xp.empty((n, io.numel), dtype=dtype) for io in sig.outputs]
    if len(out) != len(sig.outputs):
        raise ValueError(f"out: expected {len(sig.outputs)} arrays, got {len(out)}")
    bufs = []
    for io, a in zip(sig.outputs, out, strict=True):
        if (
            a.dtype != np.dtype(dtype)
            or not a.flags.c_contiguous
            or tuple(a.shape) != (n, io.numel)  # (N, nrow, ncol) would be filled column-major, scrambled
            or not _writeable(a)
        ):
            raise ValueError(
                f"out[{io.name}]: expected a C-contiguous, writeable {dtype} array of shape "
                f"(N, {io.numel}) with N={n}, got {tuple(a.shape)} {a.dtype}"
            )
        bufs.append(a.reshape(n, io.numel))
    return bufs


def shape_outputs(sig: Signature, bufs: list[Any]) -> tuple[Any, ...]:
    """(N, numel) buffers → (N, *io.shape) views (matrices column-major, as CasADi)."""
    res = []
    for io, b in zip(sig.outputs, bufs, strict=True):
        n = b.shape[0]
        res.append(b if io.ncol == 1 else b.reshape(n, io.ncol, io.nrow).transpose(0, 2, 1))
    return tuple(res)
