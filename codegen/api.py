"""One interface over the three backends: ``compile``, ``compile_rollout`` and ``load_rollout``."""

from __future__ import annotations

import os
from typing import Any

from codegen.evaluator import MapEvaluator, RolloutEvaluator
from codegen.ops import DTYPES
from codegen.sources import RolloutSources, read_rollout_sources

BACKENDS = ("c", "cuda", "casadi")


def _check(backend: str, dtype: str) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {DTYPES}, got {dtype!r}")


def compile(fn: Any, backend: str = "c", dtype: str = "float64", threads: int | None = None) -> MapEvaluator:
    """Batched evaluator of ``fn`` over a leading batch dimension.

    Args:
        fn: ``casadi.Function`` (SX, or MX that ``expand()`` turns into SX).
        backend: ``"c"`` (gcc + OpenMP), ``"cuda"`` (CuPy/NVRTC; CuPy arrays in and out) or ``"casadi"``.
        dtype: ``"float64"`` or ``"float32"`` (casadi computes in float64 and casts).
        threads: OpenMP threads for ``c`` (None: OpenMP default).

    Returns:
        ``ev(*inputs, out=None) -> tuple`` where input ``i`` has shape ``(N, *shape_i)`` — ``(N, nrow)`` for a
        column vector, ``(N, nrow, ncol)`` for a matrix, or ``(N, numel)`` flattened column-major as CasADi
        stores it — and each output likewise ``(N, *shape_o)``. ``out``: a list of C-contiguous
        ``(N, numel_o)`` arrays to fill instead of allocating.
    """
    _check(backend, dtype)
    if backend == "casadi":
        from codegen.backend_casadi import CasadiMap
        from codegen.emit import as_sx_function

        return CasadiMap(as_sx_function(fn), dtype)
    from codegen.kernels import map_source
    from codegen.ops import Style

    source, sig = map_source(fn, Style(backend, dtype))
    if backend == "c":
        from codegen.backend_c import CMap

        return CMap(source, sig, dtype, threads)
    from codegen.backend_cuda import CudaMap

    return CudaMap(source, sig, dtype)


def compile_rollout(
    step_fn: Any,
    horizon: int,
    backend: str = "c",
    dtype: str = "float32",
    threads: int | None = None,
    parallelization: str = "serial",
    fast_math: bool = False,
    split: bool = False,
) -> RolloutEvaluator:
    """Rollout evaluator for a step function.

    Args:
        step_fn: ``casadi.Function`` ``(x[nx], u[nu], k[1], p[np]) -> (x_next[nx], stage_cost[1])``.
        horizon: T, steps per rollout.
        backend: ``"c"``, ``"cuda"`` or ``"casadi"``.
        dtype: ``"float32"`` (default) or ``"float64"``.
        threads: OpenMP threads (``c``), worker threads (``casadi`` with ``parallelization="thread"``).
        parallelization: ``casadi`` only: ``Function.map`` mode, ``"serial"`` or ``"thread"``.
        fast_math: ``cuda`` only: compile with NVRTC's fast-math options (opt-in, less accurate).
        split: ``cuda`` only: the split rollout (dynamics chain, then stage costs over K x T threads).

    Returns:
        ``ev(x0, u_mean, eps, group, p, u_lo, u_hi, want_u=False, want_traj=False, out=None)
        -> RolloutResult(cost, u_used, traj)``; shapes in ``codegen.kernels``. ``ev.alloc(K, want_u,
        want_traj)`` makes reusable ``out`` buffers.
    """
    _check(backend, dtype)
    if backend == "casadi":
        from codegen.backend_casadi import CasadiRollout

        return CasadiRollout(step_fn, horizon, dtype, parallelization, threads)
    from codegen.sources import generate_rollout_sources

    return _from_sources(
        generate_rollout_sources(step_fn, (dtype,), (backend,)), backend, dtype, horizon, threads, fast_math,
        split,
    )


def load_rollout(
    source: str | os.PathLike[str] | RolloutSources,
    backend: str = "c",
    dtype: str = "float32",
    horizon: int = 50,
    threads: int | None = None,
    fast_math: bool = False,
    split: bool = False,
) -> RolloutEvaluator:
    """Rollout evaluator from pre-generated sources — no CasADi import.

    Args:
        source: a directory written by ``RolloutSources.write``, its spec ``.json``, or a ``RolloutSources``.
        backend: ``"c"`` or ``"cuda"`` (``"casadi"`` needs the symbolic step: use ``compile_rollout``).
        dtype: a precision present in the sources.
        horizon: T (the kernels take it at run time; the evaluator checks shapes against it).
        threads: OpenMP threads for ``c``.
        fast_math: ``cuda`` only: NVRTC fast-math (opt-in, less accurate).
        split: ``cuda`` only: the split rollout (dynamics chain, then stage costs over K x T threads).
    """
    _check(backend, dtype)
    if backend == "casadi":
        raise ValueError("load_rollout: the casadi backend needs the step function; use compile_rollout")
    sources = source if isinstance(source, RolloutSources) else read_rollout_sources(source)
    return _from_sources(sources, backend, dtype, horizon, threads, fast_math, split)


def _from_sources(
    sources: RolloutSources, backend: str, dtype: str, horizon: int, threads: int | None,
    fast_math: bool = False, split: bool = False,
) -> RolloutEvaluator:
    text = sources.source(backend, dtype)
    if backend == "c":
        from codegen.backend_c import CRollout

        return CRollout(text, sources.spec, dtype, horizon, threads)
    from codegen.backend_cuda import CudaRollout

    return CudaRollout(text, sources.spec, dtype, horizon, fast_math=fast_math, split=split)
