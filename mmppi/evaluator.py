"""The batched rollout evaluator of the vehicle model, on any backend.

The `c` and `cuda` kernels come from the sources that `mmppi codegen` writes into
`mmppi/generated/<model>/` (so no CasADi is needed at run time, e.g. on a GPU machine); if they are missing
they are generated on the fly from `model.build_step`. Where CasADi is installed, the committed sources are
checked against the symbolic model and the code generator (`codegen.sources.is_stale`, about 0.6 s once per
process): after a change to `model/` or `codegen/` without `mmppi codegen`, they are generated on the fly
too, with a warning, so a run never uses the kernels of an older model. Without CasADi only the recorded
layout (states, inputs, parameter blocks) is checked: another one is an error. The `casadi` backend is
CasADi's own evaluation.
"""

from __future__ import annotations

import warnings
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from codegen import RolloutEvaluator

GENERATED_DIR = Path(__file__).with_name("generated")


def model_name(n_obstacles: int, n_path_segments: int, smooth: bool = False) -> str:
    """Directory / kernel name of one model configuration, e.g. `step_o2_s4`."""
    return f"step_o{n_obstacles}_s{n_path_segments}" + ("_smooth" if smooth else "")


def model_meta(n_obstacles: int, n_path_segments: int) -> dict[str, Any]:
    """What the generated spec records about the model (checked when loading: another layout is stale,
    or an error where CasADi is missing to regenerate)."""
    from model.layout import ParamLayout
    from model.vehicle import Input, State

    layout = ParamLayout(n_obstacles=n_obstacles, n_path_segments=n_path_segments)
    return {
        "model": model_name(n_obstacles, n_path_segments),
        "states": [s.name for s in State],
        "inputs": [i.name for i in Input],
        "param_blocks": [[name, n] for name, n in layout.blocks],
    }


def generate_sources(n_obstacles: int = 2, n_path_segments: int = 4) -> Any:
    """`codegen.RolloutSources` of the model's step (needs CasADi)."""
    from codegen import generate_rollout_sources
    from model import build_step

    sm = build_step(n_obstacles=n_obstacles, n_path_segments=n_path_segments)
    fn = sm.fn
    return generate_rollout_sources(fn, meta=model_meta(n_obstacles, n_path_segments))


@cache
def committed_sources(n_obstacles: int = 2, n_path_segments: int = 4) -> Any:
    """The committed kernel sources of a model configuration, or freshly generated ones where they are
    missing or, with CasADi installed, stale against `model.build_step` (a warning says so)."""
    import codegen

    directory = GENERATED_DIR / model_name(n_obstacles, n_path_segments)
    if not directory.is_dir():
        return generate_sources(n_obstacles, n_path_segments)
    sources = codegen.read_rollout_sources(directory)
    recorded, current = sources.spec.get("meta"), model_meta(n_obstacles, n_path_segments)
    try:
        import casadi  # noqa: F401
    except ImportError:  # a machine that runs the committed kernels only (e.g. a GPU box)
        if recorded != current:  # another model's states, inputs or parameter blocks: nothing to fall back on
            raise ValueError(f"the kernels in {directory} were generated for another model layout "
                             f"({recorded}) than this code's ({current}); run `mmppi codegen` where CasADi "
                             "is installed") from None
        return sources
    from codegen.sources import is_stale
    from model import build_step

    if recorded == current and not is_stale(sources, build_step(n_obstacles=n_obstacles,
                                                                 n_path_segments=n_path_segments).fn):
        return sources
    warnings.warn(f"the kernels in {directory} are stale (model/ or the code generator changed since `mmppi "
                  "codegen`): using kernels generated now from model.build_step; run `mmppi codegen` to "
                  "update the committed ones",
                  stacklevel=2)
    return generate_sources(n_obstacles, n_path_segments)


@cache
def rollout_evaluator(backend: str = "c", dtype: str = "float32", horizon: int = 50, n_obstacles: int = 2,
                      n_path_segments: int = 4, threads: int = 0,
                      fast_math: bool = False, split: bool = False) -> RolloutEvaluator:
    """Rollout evaluator `ev(x0, u_mean, eps, group, p, u_lo, u_hi, want_u, want_traj, out)` (see codegen).
    `split`: cuda only, the split rollout (dynamics chain, then stage costs over K x T threads).

    Cached per configuration: building a kernel takes seconds, calling it microseconds.
    """
    import codegen

    threads_arg = threads or None
    if backend == "casadi":
        from model import build_step

        fn = build_step(n_obstacles=n_obstacles, n_path_segments=n_path_segments).fn
        return codegen.compile_rollout(fn, horizon, backend="casadi", dtype=dtype, threads=threads_arg)
    sources = committed_sources(n_obstacles, n_path_segments)
    return codegen.load_rollout(sources, backend=backend, dtype=dtype, horizon=horizon, threads=threads_arg,
                                fast_math=fast_math and backend == "cuda", split=split and backend == "cuda")
