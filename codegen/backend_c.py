"""``c`` backend: generated C compiled by gcc (OpenMP across sample blocks, SIMD within), called via ctypes.

ctypes releases the GIL during the call. Inputs that already have the evaluator's dtype and are
C-contiguous are passed without a copy; with ``out=`` buffers a call allocates nothing but small
validation temporaries.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from codegen.arrays import RolloutArgs, RolloutResult
from codegen.build import build_shared_library
from codegen.emit import Signature
from codegen.evaluator import MapBase, RolloutBase

_P = ctypes.c_void_p


def _ptr(a: np.ndarray | None) -> int | None:
    return None if a is None else a.ctypes.data


class CRollout(RolloutBase):
    """Rollout evaluator over a compiled C kernel (see ``codegen.kernels`` for semantics and layouts).

    Args:
        source: C source of the kernel (``codegen.kernels.rollout_source``).
        spec: its spec (``codegen.sources.rollout_spec``).
        dtype: ``"float32"`` or ``"float64"`` — must be the precision ``source`` was generated for.
        horizon: T, the number of steps.
        threads: OpenMP threads (None: OpenMP default, i.e. ``$OMP_NUM_THREADS`` or all cores).
    """

    backend = "c"

    def __init__(
        self, source: str, spec: dict[str, Any], dtype: str, horizon: int, threads: int | None = None
    ):
        self.spec, self.dtype, self.horizon, self.threads = spec, dtype, int(horizon), threads
        self.nx, self.nu, self.np = spec["nx"], spec["nu"], spec["np"]
        self.library = build_shared_library(source, f"{spec['kernel']}_rollout_{dtype}")
        self._lib = ctypes.CDLL(str(self.library))
        fn = getattr(self._lib, f"{spec['kernel']}_rollout")
        fn.argtypes = [ctypes.c_int64, ctypes.c_int, ctypes.c_int] + [_P] * 10 + [ctypes.c_int]
        fn.restype = None
        self._fn = fn

    def _run(self, a: RolloutArgs, res: RolloutResult, **launch: Any) -> None:
        self._fn(
            a.samples,
            self.horizon,
            a.groups,
            _ptr(a.x0),
            _ptr(a.u_mean),
            _ptr(a.eps),
            _ptr(a.group),
            _ptr(a.p),
            _ptr(a.u_lo),
            _ptr(a.u_hi),
            _ptr(res.cost),
            _ptr(res.u_used),
            _ptr(res.traj),
            self.threads or 0,
        )


class CMap(MapBase):
    """Batched evaluation of a function over N samples with a compiled C kernel.

    Args:
        source: C source from ``codegen.kernels.map_source``.
        sig: the function's signature.
        dtype: precision the source was generated for.
        threads: OpenMP threads (None: OpenMP default).
    """

    backend = "c"

    def __init__(self, source: str, sig: Signature, dtype: str, threads: int | None = None):
        from codegen.kernels import c_identifier

        self.signature, self.dtype, self.threads = sig, dtype, threads
        self.library = build_shared_library(source, f"{c_identifier(sig.name)}_map_{dtype}")
        self._lib = ctypes.CDLL(str(self.library))
        fn = getattr(self._lib, f"{c_identifier(sig.name)}_map")
        fn.argtypes = [ctypes.c_int64] + [_P] * (len(sig.inputs) + len(sig.outputs)) + [ctypes.c_int]
        fn.restype = None
        self._fn = fn

    def _run(self, n: int, flat: list[Any], bufs: list[Any]) -> None:
        self._fn(n, *[_ptr(a) for a in flat], *[_ptr(b) for b in bufs], self.threads or 0)
