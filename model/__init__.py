"""Symbolic single source of truth: vehicle model, tyre, reference path and cost (CasADi SX).

`build_step()` assembles `step(x, u, k, p) -> (x_next, stage_cost)`; `ParamLayout` packs `p`.
`model.params` and `model.layout` need no CasADi; the rest is imported lazily so a machine without CasADi
(a GPU box running pre-generated kernels) can still pack parameters.
"""

from model.layout import ParamLayout
from model.params import CostWeights, Limits, VehicleParams, load_toml, save_toml
from model.path import ReferencePath

__all__ = [
    "CostWeights", "Input", "Limits", "NU", "NX", "ParamLayout", "ReferencePath", "State", "StepModel",
    "VehicleParams", "build_step", "load_toml", "save_toml",
]


def __getattr__(name: str):
    if name in ("build_step", "StepModel"):
        from model import step
        return getattr(step, name)
    if name in ("State", "Input", "NX", "NU"):
        from model import vehicle
        return getattr(vehicle, name)
    raise AttributeError(f"module 'model' has no attribute {name!r}")
