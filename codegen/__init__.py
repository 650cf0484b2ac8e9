"""Generic code generation: any CasADi SX ``Function`` → C / CUDA source → compiled batched evaluator.

Knows nothing about vehicles. Public interface:

- ``compile(fn, backend, dtype)``: batched map over a leading batch dimension.
- ``compile_rollout(step_fn, horizon, backend, dtype)``: K-sample, T-step rollouts of a step function
  ``(x[nx], u[nu], k[1], p[np]) -> (x_next[nx], stage_cost[1])`` with M parameter/mean groups.
- ``generate_rollout_sources(step_fn)`` / ``load_rollout(path, backend, dtype, horizon)``: write kernel
  sources once (needs CasADi), build evaluators from them later (no CasADi).

Every evaluator satisfies ``RolloutEvaluator`` / ``MapEvaluator`` (``codegen.evaluator``).

Backends: ``"c"`` (gcc, OpenMP + SIMD), ``"cuda"`` (CuPy/NVRTC), ``"casadi"`` (reference). ``import codegen``
does not import CasADi or CuPy; each is imported when first needed.
"""

from codegen.api import BACKENDS, compile, compile_rollout, load_rollout
from codegen.arrays import RolloutResult
from codegen.backend_cuda import CudaUnavailableError
from codegen.build import CompileError, CompilerNotFoundError
from codegen.emit import UnsupportedOpError
from codegen.evaluator import MapEvaluator, RolloutEvaluator
from codegen.sources import RolloutSources, generate_rollout_sources, read_rollout_sources

__all__ = [
    "BACKENDS",
    "CompileError",
    "CompilerNotFoundError",
    "CudaUnavailableError",
    "MapEvaluator",
    "RolloutEvaluator",
    "RolloutResult",
    "RolloutSources",
    "UnsupportedOpError",
    "compile",
    "compile_rollout",
    "generate_rollout_sources",
    "load_rollout",
    "read_rollout_sources",
]
