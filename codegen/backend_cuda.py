"""``cuda`` backend: generated CUDA compiled with NVRTC through CuPy's ``RawModule``; one thread per sample.

Arrays stay on the device: pass CuPy arrays (host arrays are copied over, the slow path) and get CuPy
arrays back. A call launches one kernel and does no host round trip; only the outputs asked for are
written. Group indices are not checked on the host (that would need a device→host copy); the kernel
writes NaN for a sample whose group is out of range.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from codegen.arrays import RolloutArgs, RolloutResult
from codegen.build import CompileError, atomic_write, cache_dir, source_hash
from codegen.emit import Signature
from codegen.evaluator import MapBase, RolloutBase

#: IEEE-exact float32 division and square root: the reference option set. Its float32 denormals are flushed
#: all the same: CuPy (14.2) adds -ftz=true to every NVRTC compile, so this set differs from the default
#: only in the division and square root (the -ftz=true below is kept to say so, and for other CuPys).
IEEE_NVRTC_OPTIONS = ("--std=c++14",)
#: Default NVRTC options: float32 denormals flushed to zero and division / square root to within 2 ulp
#: (float64 code is unaffected); sin/exp/log stay the accurate library versions. Measured on the vehicle
#: rollout (K = 2600, T = 50): H100 0.145 ms against 0.254 ms IEEE, worst float32 cost error 4.5e-6 against
#: the float64 reference (H200: 5.2e-6), inside the float32 accuracy tests (BENCHMARKS.md).
NVRTC_OPTIONS = IEEE_NVRTC_OPTIONS + ("-ftz=true", "-prec-div=false", "-prec-sqrt=false")
#: Opt-in (`fast_math=True`): hardware approximations of sin/cos/exp/log/div/sqrt and flushed denormals.
#: Measured on an H100 for the vehicle step (K = 2600, T = 50): 3.1x faster, worst float32 rollout cost
#: error 5.8e-5 against the float64 reference (BENCHMARKS.md).
FAST_MATH_OPTIONS = ("--use_fast_math",)


class CudaUnavailableError(RuntimeError):
    """CuPy or a CUDA GPU is missing; the message says which and suggests the c backend."""


def require_cupy() -> Any:
    """Import CuPy and check that a GPU is visible; CudaUnavailableError otherwise."""
    try:
        import cupy
    except ImportError as err:
        raise CudaUnavailableError(
            "backend='cuda' needs CuPy (pip install 'mmppi[cuda]', i.e. cupy-cuda13x); "
            "use backend='c' or 'casadi' on machines without a GPU"
        ) from err
    try:
        count = cupy.cuda.runtime.getDeviceCount()
    except Exception as err:  # CuPy raises CUDARuntimeError when no driver is loaded
        raise CudaUnavailableError(f"backend='cuda': no usable CUDA device ({err}); use backend='c'") from err
    if count < 1:
        raise CudaUnavailableError("backend='cuda': no CUDA device found; use backend='c'")
    return cupy


def load_module(source: str, kernel: str | tuple[str, ...], stem: str, fast_math: bool = False) -> Any:
    """Compile ``source`` with NVRTC and return its CuPy function ``kernel`` (a tuple of names: a tuple of
    functions of the one module).

    The source is also written to the build cache so that a compile error can name a file to look at.
    CuPy keeps its own on-disk cache of compiled modules (keyed by source and options).
    """
    cupy = require_cupy()
    path = cache_dir() / f"{stem}_{source_hash(source)[:20]}.cu"
    if not path.exists():
        atomic_write(path, source)
    try:
        options = NVRTC_OPTIONS + (FAST_MATH_OPTIONS if fast_math else ())
        module = cupy.RawModule(code=source, options=options)
        if isinstance(kernel, str):
            return module.get_function(kernel)
        return tuple(module.get_function(k) for k in kernel)
    except Exception as err:
        if type(err).__name__ != "CompileException":
            raise
        raise CompileError(f"NVRTC failed to compile CUDA source {path}:\n{err}") from err


def _grid(n: int, threads: int | None) -> tuple[tuple[int], tuple[int]]:
    if threads is None:
        # Small batches: smaller blocks spread the work over more SMs (one thread per sample is
        # latency-bound, so occupancy per SM matters less than the number of SMs busy).
        threads = 128 if n >= 128 * 264 else 64 if n >= 64 * 132 else 32
    return ((max(1, -(-n // threads)),), (threads,))


class CudaRollout(RolloutBase):
    """Rollout evaluator over a CUDA kernel (see ``codegen.kernels`` for semantics and layouts).

    Args:
        source: CUDA source (``codegen.kernels.rollout_source`` with the cuda dialect).
        spec: its spec.
        dtype: precision the source was generated for.
        horizon: T.
        block_threads: CUDA threads per block (None: chosen from K).
        fast_math: compile with `FAST_MATH_OPTIONS` (opt-in; see there).
        split: run the split form (``codegen.kernels.CUDA_SPLIT``): the dynamics chain, then the stage
            costs over K x T threads, then their sums -- three launches; the same results.
    """

    backend = "cuda"
    check_groups = False  # a host check would cost a device-to-host copy; the kernel writes NaN instead

    def __init__(
        self, source: str, spec: dict[str, Any], dtype: str, horizon: int, block_threads: int | None = None,
        fast_math: bool = False, split: bool = False,
    ):
        self.cupy = self.xp = require_cupy()
        self.spec, self.dtype, self.horizon, self.block_threads = spec, dtype, int(horizon), block_threads
        self.nx, self.nu, self.np = spec["nx"], spec["nu"], spec["np"]
        self.fast_math, self.split = bool(fast_math), bool(split)
        name = spec["kernel"]
        if self.split and f"{name}_stage_cost" not in source:
            raise ValueError(f"the CUDA source of {name!r} has no split kernels: regenerate it "
                             "(mmppi codegen)")
        names = (f"{name}_rollout",) + ((f"{name}_dynamics", f"{name}_stage_cost", f"{name}_sum_stages")
                                        if self.split else ())
        kernels = load_module(source, names, f"{name}_rollout_{dtype}", self.fast_math)
        self._kernel = kernels[0]
        self._split_kernels = kernels[1:]
        self._scratch: dict[int, tuple[Any, Any, Any]] = {}  # split: per K, (u_used, traj, stage) buffers

    def _run(self, a: RolloutArgs, res: RolloutResult, stream: Any = None) -> None:
        """Launch on ``stream`` (default: the current stream); asynchronous, no host round trip."""
        if self.split:
            self._run_split(a, res, stream)
            return
        null = np.uintp(0)
        args = (
            np.int64(a.samples),
            np.int32(self.horizon),
            np.int32(a.groups),
            a.x0,
            a.u_mean,
            a.eps,
            a.group,
            a.p,
            a.u_lo,
            a.u_hi,
            res.cost,
            null if res.u_used is None else res.u_used,
            null if res.traj is None else res.traj,
        )
        grid, block = _grid(a.samples, self.block_threads)
        self._kernel(grid, block, args, stream=stream)


    def _run_split(self, a: RolloutArgs, res: RolloutResult, stream: Any) -> None:
        """The three launches of the split form; u_used and traj go to scratch buffers when not asked for
        (allocated on the first call of each K: before any CUDA graph capture of it)."""
        K, cp = a.samples, self.cupy
        if K not in self._scratch:
            self._scratch[K] = (cp.empty((self.horizon, self.nu, K), self.dtype),
                                cp.empty((self.horizon + 1, self.nx, K), self.dtype),
                                cp.empty((self.horizon, K), self.dtype))
        u_s, x_s, stage = self._scratch[K]
        u_used = u_s if res.u_used is None else res.u_used
        traj = x_s if res.traj is None else res.traj
        dynamics, stage_cost, sum_stages = self._split_kernels
        grid, block = _grid(K, self.block_threads)
        T, M = np.int32(self.horizon), np.int32(a.groups)
        dynamics(grid, block, (np.int64(K), T, M, a.x0, a.u_mean, a.eps, a.group, a.p, a.u_lo, a.u_hi, u_used,
                               traj), stream=stream)
        stage_cost((-(-K // 128), self.horizon), (128,),
                   (np.int64(K), T, M, a.group, a.p, u_used, traj, stage), stream=stream)
        sum_stages(grid, block, (np.int64(K), T, stage, res.cost), stream=stream)


class CudaMap(MapBase):
    """Batched evaluation of a function on the device, one thread per row (inputs (N, *shape))."""

    backend = "cuda"

    def __init__(self, source: str, sig: Signature, dtype: str):
        from codegen.kernels import c_identifier

        self.cupy = self.xp = require_cupy()
        self.signature, self.dtype = sig, dtype
        name = c_identifier(sig.name)
        self._kernel = load_module(source, f"{name}_map", f"{name}_map_{dtype}")

    def _run(self, n: int, flat: list[Any], bufs: list[Any]) -> None:
        grid, block = _grid(n, None)
        self._kernel(grid, block, (np.int64(n), *flat, *bufs))
