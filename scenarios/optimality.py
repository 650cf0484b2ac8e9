"""Per-step optimality of a controller's plan against the converged NLP optimum from the same state.

At every control step of a closed-loop run, the plan the controller applies is scored on the NLP's smooth
cost (`model.build_step(smooth=True)`, the same obstacles, path and speed) and IPOPT is run to convergence
from that plan (generated derivatives, no time limit, hard no-overlap constraints): its optimum is a local
optimum at most as costly as the plan, unless the plan overlaps an obstacle. The gap of a step is

    gap = (J_plan - J_nlp) / max(|J_nlp|, 1)

(`mmppi compare`, on by default; `scenarios.figures.plot_optimality`). The solve is outside the
controller's loop: it changes nothing in the run and is not counted in its solve times.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: a gap below this is counted as "at the optimum" (IPOPT's tolerance and the smooth cost's rounding)
AT_OPTIMUM = 1e-3


class OptimalityCheck:
    """Call `check(x, obstacles, u_plan)` once per control step; `arrays()` and `summary()` at the end."""

    def __init__(self, controller_settings: Any = None, **task: Any) -> None:
        """`controller_settings`: the checked controller's settings; the NLP takes their shared fields
        (`ControllerSettings`: horizon, step, obstacle and path slots, ...) so that it scores the same
        horizon on the same model, and NLPSettings' defaults for what they lack."""
        import dataclasses

        from mmppi.nlp import NLPController, NLPSettings
        from mmppi.settings import ControllerSettings

        shared = {f.name: getattr(controller_settings, f.name) for f in dataclasses.fields(ControllerSettings)
                  if hasattr(controller_settings, f.name)}
        settings = NLPSettings(**shared, max_wall_time_s=math.inf, unconverged="fallback")
        self.nlp = NLPController(settings, **task)
        self.plan_cost: list[float] = []
        self.optimum: list[float] = []

    def check(self, x: np.ndarray, obstacles: np.ndarray, u_plan: np.ndarray) -> None:
        nlp = self.nlp
        plan_cost, optimum = math.nan, math.nan
        if np.all(np.isfinite(x)) and np.all(np.isfinite(u_plan)):
            p, _ = nlp.task.params(x, obstacles)
            _, plan_cost = nlp.problem.roll(x, np.asarray(u_plan, dtype=float), p)
            nlp.reset(u_init=u_plan)
            res = nlp.step(x, obstacles, shift=False)
            if not res.fallback and res.converged:
                optimum = res.cost
        self.plan_cost.append(float(plan_cost))
        self.optimum.append(float(optimum))

    def arrays(self) -> dict[str, np.ndarray]:
        return {"plan_cost_smooth": np.array(self.plan_cost), "nlp_optimum": np.array(self.optimum)}

    def summary(self) -> dict[str, Any]:
        a, b = np.array(self.plan_cost), np.array(self.optimum)
        ok = np.isfinite(a) & np.isfinite(b)
        gap = (a[ok] - b[ok]) / np.maximum(np.abs(b[ok]), 1.0)
        return {
            "definition": "(J_plan - J_nlp) / max(|J_nlp|, 1), smooth cost, IPOPT from the plan",
            "steps": int(a.size), "solved": int(ok.sum()),
            "gap_median": float(np.median(gap)) if gap.size else None,
            "gap_p90": float(np.percentile(gap, 90)) if gap.size else None,
            "gap_max": float(gap.max()) if gap.size else None,
            "steps_at_optimum": int((gap < AT_OPTIMUM).sum()),
        }


__all__ = ["AT_OPTIMUM", "OptimalityCheck"]
