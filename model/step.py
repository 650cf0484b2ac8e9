"""The assembled model: one CasADi SX function `step(x, u, k, p) -> (x_next, stage_cost)`.

This is what `codegen` compiles and what every controller evaluates. `p` is the flat parameter vector of
`model.layout.ParamLayout` (vehicle, limits, weights, reference, road, path, obstacles): everything a
scenario or a mode changes is a runtime parameter, so one generated kernel serves all of them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from model.cost import TERMS, CostContext, stage_terms, weighted_terms
from model.layout import DEFAULT_DT_S, ParamLayout
from model.params import CostWeights, Limits, VehicleParams
from model.vehicle import NU, NX, Input, State, rk2_step


def _rows(v: ca.SX, n_rows: int, n_cols: int) -> list[list[ca.SX]]:
    return [[v[i * n_cols + j] for j in range(n_cols)] for i in range(n_rows)]


def unpack_symbolic(p: ca.SX, layout: ParamLayout) -> tuple[VehicleParams, Limits, CostWeights, CostContext]:
    """Symbolic views of each block of `p` (dataclass instances holding SX entries)."""
    def block(name: str) -> list[ca.SX]:
        sl = layout.slice(name)
        return [p[i] for i in range(sl.start, sl.stop)]

    veh = VehicleParams.symbolic(block("vehicle"))
    lim = Limits.symbolic(block("limits"))
    weights = CostWeights.symbolic(block("weights"))
    v_ref, dt = block("reference")
    left, right = block("road")
    ctx = CostContext(
        vehicle=veh, limits=lim, v_ref_mps=v_ref, dt_s=dt, left_edge_m=left, right_edge_m=right,
        path_segments=_rows(p[layout.slice("path")], layout.n_path_segments, 5),
        obstacles=_rows(p[layout.slice("obstacles")], layout.n_obstacles, 6),
    )
    return veh, lim, weights, ctx


@dataclass(frozen=True)
class StepModel:
    """The compiled-to-be step function with its parameter layout and helpers.

    `fn`:        step(x[9], u[2], k[1], p[size]) -> (x_next[9], stage_cost[1])
    `breakdown`: terms(x[9], u[2], k[1], p) -> weighted cost of each term in `TERMS` (x is the state
                 *before* the step, as for `fn`), for logging which term drives a plan.
    `terms`:     terms(x_next[9], u[2], k[1], p) -> *unweighted* value of each term at a given
                 post-step state (tests, analysis).
    """

    layout: ParamLayout
    smooth: bool
    fn: ca.Function = field(repr=False)
    breakdown: ca.Function = field(repr=False)
    terms: ca.Function = field(repr=False)

    @property
    def nx(self) -> int:
        return NX

    @property
    def nu(self) -> int:
        return NU

    @property
    def n_params(self) -> int:
        return self.layout.size

    def default_p(self, **pack_kwargs) -> np.ndarray:
        """`p` for the default car on a straight road with no obstacles (keywords as `ParamLayout.pack`)."""
        return self.layout.pack(**pack_kwargs)

    @staticmethod
    def x0_example(speed_mps: float = 20.0) -> np.ndarray:
        """Straight driving at `speed_mps` on the path origin."""
        x0 = np.zeros(NX)
        x0[State.VX] = speed_mps
        return x0

    @staticmethod
    def u_bounds(limits: Limits | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Input box (rate limits) (u_lo, u_hi) from `Limits`."""
        lim = limits or Limits()
        hi = np.zeros(NU)
        hi[Input.DELTA_RATE], hi[Input.JERK] = lim.max_steer_rate_radps, lim.max_jerk_mps3
        return -hi, hi

    def __call__(self, x: np.ndarray, u: np.ndarray, k: float, p: np.ndarray) -> tuple[np.ndarray, float]:
        """Numeric evaluation through CasADi (reference backend) for one sample."""
        self.layout.check(p)
        x_next, cost = self.fn(x, u, k, p)
        return np.asarray(x_next).ravel(), float(cost)


def build_step(n_obstacles: int = 2, n_path_segments: int = 4, smooth: bool = False) -> StepModel:
    """Assemble `step` from `model.vehicle` (RK2 with dt from `p`) and `model.cost` (all `TERMS`)."""
    layout = ParamLayout(n_obstacles=n_obstacles, n_path_segments=n_path_segments)
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    k, p = ca.SX.sym("k"), ca.SX.sym("p", layout.size)
    veh, _, weights, ctx = unpack_symbolic(p, layout)
    x_next = rk2_step(x, u, ctx.dt_s, veh)
    terms = weighted_terms(stage_terms(x_next, u, k, ctx, smooth=smooth), weights)
    cost = sum(terms[1:], terms[0])
    names_in, names_out = ["x", "u", "k", "p"], ["x_next", "stage_cost"]
    suffix = "_smooth" if smooth else ""
    # cse: common subexpressions of the two RK2 stages and the cost are merged (~9 % fewer instructions)
    fn = ca.Function(f"step{suffix}", [x, u, k, p], [x_next, cost], names_in, names_out, {"cse": True})
    breakdown = ca.Function(f"cost_terms{suffix}", [x, u, k, p], [ca.vertcat(*terms)], names_in, ["terms"])
    raw = stage_terms(x, u, k, ctx, smooth=smooth)
    raw_fn = ca.Function(f"raw_terms{suffix}", [x, u, k, p], [ca.vertcat(*(raw[t] for t in TERMS))],
                         ["x_next", "u", "k", "p"], ["terms"])
    return StepModel(layout=layout, smooth=smooth, fn=fn, breakdown=breakdown, terms=raw_fn)


__all__ = ["DEFAULT_DT_S", "TERMS", "StepModel", "build_step", "unpack_symbolic"]
