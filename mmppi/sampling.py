"""Gaussian input perturbations for MPPI: randomised Sobol (quasi-Monte Carlo) and pseudo-random.

Both samplers write straight into the rollout's sample-contiguous layout `eps[t, i, j]` of shape
(T, nu, K) — dimension d = t * nu + i of a T * nu = 100-dimensional point, sample j — as
`sigma[i] * z` with z standard normal. The heavy lifting is a small hand-written kernel
(`mmppi/kernels/sampling.c`, `.cu`): no per-step scipy, no per-step host work on the GPU.

**Sobol.** At construction scipy's `qmc.Sobol(d=T*nu, scramble=True)` (LMS + digital-shift scrambling)
gives the first `n_base` points (a power of two >= the largest mode's sample count) as 32-bit integer
digits. Every call then applies a *fresh random digital shift* per dimension and per mode (XOR with
random 32-bit words) — a valid re-randomisation of a scrambled net (each point uniform on [0, 1)^D, the
(t, m, s)-net structure kept) — and maps to normals with an inverse-CDF approximation (|z| <= 5.3, points
kept 2^-24 away from 0 and 1). A mode with n samples takes the first n points of the sequence: exactly
balanced when n is a power of two; for other n a prefix of a (t, s)-sequence, still low-discrepancy but not
exactly balanced (K = 2600 split 40/20/20/20 gives 1040 + 3 x 520). Each mode gets its own shift, so modes
never share a perturbation pattern.

**Pseudo-random** (the MPPI baseline): a counter-based integer hash of (seed, call, index) mapped through
the same inverse CDF — i.i.d. N(0, sigma^2) up to the 23-bit uniform grid.
"""

from __future__ import annotations

import ctypes
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

KERNEL_DIR = Path(__file__).with_name("kernels")
_CTYPE = {"float32": ctypes.c_float, "float64": ctypes.c_double}
_CNAME = {"float32": "float", "float64": "double"}


def sobol_base(dim: int, n_base: int, seed: int) -> np.ndarray:
    """Integer digits (dim, n_base) uint32 of the first n_base scrambled Sobol points (scipy reference)."""
    from scipy.stats import qmc

    if n_base & (n_base - 1):
        raise ValueError(f"n_base = {n_base} must be a power of two")
    points = qmc.Sobol(d=dim, scramble=True, bits=32, seed=seed).random(n_base)  # exact multiples of 2^-32
    return np.ascontiguousarray((points * 2.0**32).astype(np.uint64).astype(np.uint32).T)


@cache
def _c_library(dtype: str) -> Any:
    from codegen.build import build_shared_library

    source = f"#define REAL {_CNAME[dtype]}\n" + (KERNEL_DIR / "sampling.c").read_text()
    lib = ctypes.CDLL(str(build_shared_library(source, f"mmppi_sampling_{dtype}")))
    real_p, u32_p = ctypes.POINTER(_CTYPE[dtype]), ctypes.POINTER(ctypes.c_uint32)
    i = ctypes.c_int
    i32_p = ctypes.POINTER(ctypes.c_int32)
    lib.sobol_normal.argtypes = [u32_p, i, i, i, i, u32_p, real_p, real_p, i, i]
    lib.sobol_normal_blocks.argtypes = [u32_p, i, i, i, i, i32_p, u32_p, real_p, real_p, i]
    lib.hash_normal.argtypes = [ctypes.c_uint32, i, i, i, real_p, real_p, i, i]
    lib.sobol_normal.restype = lib.sobol_normal_blocks.restype = lib.hash_normal.restype = None
    return lib


@cache
def _cuda_kernels(dtype: str) -> dict[str, Any]:
    from codegen.backend_cuda import load_module

    source = f"#define REAL {_CNAME[dtype]}\n" + (KERNEL_DIR / "sampling.cu").read_text()
    names = ("sobol_normal", "hash_normal")
    return dict(zip(names, load_module(source, names, f"mmppi_sampling_{dtype}"), strict=True))


def _ptr(a: np.ndarray, ctype: Any) -> Any:
    return a.ctypes.data_as(ctypes.POINTER(ctype))


class _Sampler:
    """Shared: layout, sigma, backend dispatch. `sample(counts, out)` fills out (T, nu, K)."""

    def __init__(self, horizon: int, sigma: np.ndarray, backend: str = "c", dtype: str = "float32",
                 seed: int = 0) -> None:
        sigma = np.asarray(sigma, dtype=float).ravel()
        if horizon < 1:
            raise ValueError(f"horizon = {horizon}: must be >= 1")
        if sigma.size < 1 or not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            raise ValueError(f"sigma = {sigma.tolist()}: must be finite and >= 0, one per input")
        if backend not in ("c", "cuda", "numpy"):
            raise ValueError(f"sampler backend must be 'c', 'cuda' or 'numpy', got {backend!r}")
        if dtype not in _CTYPE:
            raise ValueError(f"dtype must be one of {tuple(_CTYPE)}, got {dtype!r}")
        self.horizon, self.nu, self.dim = horizon, sigma.size, horizon * sigma.size
        self.backend, self.dtype = backend, dtype
        self.rng = np.random.default_rng(seed)
        self.xp = np
        self.sigma = sigma.astype(dtype)
        if backend == "cuda":
            import cupy as cp

            self.xp = cp
            self.sigma = cp.asarray(self.sigma)
        elif backend == "c":
            # build (or load from the cache) the kernels now, so that a cold build cache costs the
            # constructor and never the first control step's solve time
            _c_library(dtype)

    def empty(self, samples: int) -> Any:
        return self.xp.empty((self.horizon, self.nu, samples), dtype=self.dtype)

    def _out(self, counts: list[int], out: Any | None) -> Any:
        """The output array, checked: the kernels write a C-contiguous, writeable (T, nu, sum(counts))
        array of the sampler's dtype (a strided view would get scrambled numbers, a reversed one writes past
        its end); counts are integers >= 0."""
        if any(isinstance(n, bool) or int(n) != n or n < 0 for n in counts):
            raise ValueError(f"counts = {list(counts)}: must be integers >= 0")
        total = int(sum(counts))
        out = self.empty(total) if out is None else out
        if out.shape != (self.horizon, self.nu, total) or str(out.dtype) != self.dtype:
            raise ValueError(f"out must be {self.dtype} of shape {(self.horizon, self.nu, total)}, "
                             f"got {out.dtype} {out.shape}")
        if not out.flags.c_contiguous or not getattr(out.flags, "writeable", True):
            raise ValueError("out must be a C-contiguous, writeable array (a view or a read-only array would "
                             "be filled wrongly)")
        return out

    def sample(self, counts: list[int], out: Any | None = None) -> Any:
        """Fill (T, nu, sum(counts)) with perturbations; block g (counts[g] columns) is one mode. On cuda:
        the host draws the random words (`draw`), one upload, the kernels (`launch`)."""
        out = self._out(counts, out)
        if self.backend == "cuda":
            self.launch(counts, out, self.xp.asarray(self.draw(counts)))
            return out
        col = 0
        extra = self._prepare(len(counts))
        for g, n in enumerate(counts):
            if n:
                self._fill(g, n, out, col, None if extra is None else extra[g])
            col += n
        return out

    def _prepare(self, groups: int) -> Any:
        """Per-call data shared by the groups' fills (None: nothing)."""
        return None

    # --- the device path of a captured step (mmppi.device_step): random words staged, kernels fixed ----
    #: uint32 random words per block that one call draws on the host (`draw`)
    words_per_block = 1

    def draw(self, counts: list[int]) -> np.ndarray:
        """This call's random words (len(counts), words_per_block) uint32, drawn as `sample` would."""
        raise NotImplementedError

    def launch(self, counts: list[int], out: Any, words: Any) -> None:
        """cuda: fill out (T, nu, K) from the device copy of `draw`'s words; only kernel launches on the
        current stream, no allocation and no host transfer, so a CUDA graph can capture it."""
        raise NotImplementedError


class SobolSampler(_Sampler):
    """Randomised Sobol perturbations (module docstring). `max_block`: largest per-mode sample count."""

    def __init__(self, horizon: int, sigma: np.ndarray, max_block: int, backend: str = "c",
                 dtype: str = "float32", seed: int = 0) -> None:
        super().__init__(horizon, sigma, backend, dtype, seed)
        if max_block < 1:
            raise ValueError(f"max_block = {max_block}: must be >= 1")
        self.n_base = 1 << int(np.ceil(np.log2(max_block)))
        base = sobol_base(self.dim, self.n_base, seed)
        self.base = self.xp.asarray(base)

    def sample(self, counts: list[int], out: Any | None = None) -> Any:
        """As `_Sampler.sample`; on the c backend all blocks in one call."""
        if self.backend != "c":
            return super().sample(counts, out)
        out = self._out(counts, out)
        if max(counts, default=0) > self.n_base:
            raise ValueError(f"{max(counts)} samples in one mode but the Sobol table holds {self.n_base} "
                             "(raise max_block)")
        shifts = self._prepare(len(counts))
        n = np.ascontiguousarray(counts, dtype=np.int32)
        _c_library(self.dtype).sobol_normal_blocks(
            _ptr(self.base, ctypes.c_uint32), self.n_base, self.dim, self.nu, len(counts),
            _ptr(n, ctypes.c_int32), _ptr(shifts, ctypes.c_uint32), _ptr(self.sigma, _CTYPE[self.dtype]),
            _ptr(out, _CTYPE[self.dtype]), out.shape[2])
        return out

    def _prepare(self, groups: int) -> Any:
        """Fresh digital shifts (groups, D) for the c and numpy fills (cuda: `draw` and `launch`)."""
        return self.draw([0] * groups)

    @property
    def words_per_block(self) -> int:  # type: ignore[override]
        return self.dim  # one digital shift per dimension

    def draw(self, counts: list[int]) -> np.ndarray:
        """Fresh random digital shifts (blocks, D), one per block and dimension."""
        return self.rng.integers(0, 2**32, size=(len(counts), self.dim), dtype=np.uint32)

    def launch(self, counts: list[int], out: Any, words: Any) -> None:
        if max(counts, default=0) > self.n_base:
            raise ValueError(f"{max(counts)} samples in one mode but the Sobol table holds {self.n_base} "
                             "(raise max_block)")
        kernel, block, col = _cuda_kernels(self.dtype)["sobol_normal"], 128, 0
        for g, n in enumerate(counts):
            if n:
                kernel(((n + block - 1) // block, self.dim), (block,),
                       (self.base, np.int32(self.n_base), np.int32(self.dim), np.int32(self.nu), np.int32(n),
                        words[g], self.sigma, out, np.int32(out.shape[2]), np.int32(col)))
            col += n

    def _fill(self, group: int, n: int, out: Any, col0: int, shift: Any) -> None:
        if n > self.n_base:
            raise ValueError(f"{n} samples in one mode but the Sobol table holds {self.n_base} "
                             "(raise max_block)")
        K = out.shape[2]
        if self.backend == "c":
            lib = _c_library(self.dtype)
            lib.sobol_normal(_ptr(self.base, ctypes.c_uint32), self.n_base, self.dim, self.nu, n,
                             _ptr(shift, ctypes.c_uint32), _ptr(self.sigma, _CTYPE[self.dtype]),
                             _ptr(out, _CTYPE[self.dtype]), K, col0)
        else:  # numpy reference (tests): same mapping through scipy's exact inverse CDF
            from scipy.special import ndtri

            u = ((self.base[:, :n] ^ shift[:, None]) >> 9).astype(float) * 2.0**-23 + 2.0**-24
            z = ndtri(u) * np.tile(self.sigma.astype(float), self.horizon)[:, None]
            out.reshape(self.dim, K)[:, col0:col0 + n] = z


def _hash32(x: Any) -> Any:
    """The kernels' "lowbias32" integer hash (mmppi/kernels/sampling.c), elementwise on uint32 arrays."""
    x = np.asarray(x, dtype=np.uint32)
    with np.errstate(over="ignore"):  # uint32 products wrap modulo 2^32, as in C
        x = x ^ (x >> np.uint32(16))
        x = x * np.uint32(0x7FEB352D)
        x = x ^ (x >> np.uint32(15))
        x = x * np.uint32(0x846CA68B)
        return x ^ (x >> np.uint32(16))


class GaussianSampler(_Sampler):
    """Pseudo-random i.i.d. Gaussian perturbations (the baseline MPPI's distribution)."""

    def __init__(self, horizon: int, sigma: np.ndarray, backend: str = "c", dtype: str = "float32",
                 seed: int = 0) -> None:
        super().__init__(horizon, sigma, backend, dtype, seed)
        self._calls = 0
        self._seed = int(seed) & 0xFFFFFFFF

    def _key(self) -> np.uint32:
        """The next block's hash seed (one per filled block, counted over calls)."""
        self._calls += 1
        return np.uint32((self._seed * 0x9E3779B1 + self._calls * 0x85EBCA77) & 0xFFFFFFFF)

    def draw(self, counts: list[int]) -> np.ndarray:
        return np.array([[self._key() if n else 0] for n in counts], dtype=np.uint32)

    def launch(self, counts: list[int], out: Any, words: Any) -> None:
        kernel, block, col = _cuda_kernels(self.dtype)["hash_normal"], 128, 0
        for g, n in enumerate(counts):
            if n:
                kernel(((n + block - 1) // block, self.dim), (block,),
                       (words[g], np.int32(self.dim), np.int32(self.nu), np.int32(n), self.sigma, out,
                        np.int32(out.shape[2]), np.int32(col)))
            col += n

    def _fill(self, group: int, n: int, out: Any, col0: int, extra: Any = None) -> None:
        K = out.shape[2]
        if self.backend == "c":
            key = self._key()
            _c_library(self.dtype).hash_normal(int(key), self.dim, self.nu, n,
                                               _ptr(self.sigma, _CTYPE[self.dtype]),
                                               _ptr(out, _CTYPE[self.dtype]), K, col0)
        else:  # numpy reference (the casadi backend): the C kernel's hash and mapping, exact inverse CDF
            from scipy.special import ndtri

            key = _hash32(np.uint32(self._key()) ^ np.uint32(0x9E3779B9))
            off = (np.arange(self.dim, dtype=np.uint32)[:, None] * np.uint32(K) + np.uint32(col0)
                   + np.arange(n, dtype=np.uint32)[None, :])
            u = (_hash32(key ^ _hash32(off)) >> 9).astype(float) * 2.0**-23 + 2.0**-24
            z = ndtri(u) * np.tile(self.sigma.astype(float), self.horizon)[:, None]
            out.reshape(self.dim, K)[:, col0:col0 + n] = z
