"""Multiple-shooting transcription of the MPC problem and its CasADi solvers (IPOPT, FATROP).

Decision variables, stage-wise (the order FATROP's structure detection needs):

    w = [x_0, u_0, x_1, u_1, ..., x_{T-1}, u_{T-1}, x_T]          ((T+1) nx + T nu entries)

Parameters P = [x0 (nx), p (ParamLayout.size)]. With `step = build_step(smooth=True).fn`:

    min_w  sum_k stage_cost_k,       (x_next_k, stage_cost_k) = step(x_k, u_k, k, p)
    s.t.   x_0 = x0,  x_{k+1} = x_next_k            (k = 0 .. T-1, equality constraints, stage order)
           |u_k[DELTA_RATE]| <= max_steer_rate,  |u_k[JERK]| <= max_jerk     (simple bounds)
           |c_i(x_{k+1}) - o_j((k+1) dt)|^2 >= (r_ego + r_j)^2   for active obstacle slots j, ego circles i
                                             (optional, `hard_obstacles`: no overlap, margin 0)

Every other limit (the obstacle safety distance, road edges, friction circle, steer / acceleration /
sideslip / yaw-rate / low-speed limits) is the smooth cost term of `model.cost`, i.e. a penalty — see
docs/nlp.md for why the obstacle overlap is also a hard constraint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from mmppi import nlp_derivatives
from model import build_step
from model.cost import ego_circle_centres
from model.params import EGO_CIRCLES
from model.step import unpack_symbolic
from model.vehicle import NU, NX

#: added to an inactive slot's collision constraint so that it always holds [m^2]
INACTIVE_SLACK_M2 = 1e6


@dataclass(frozen=True)
class Transcription:
    """The parametric NLP and the index maps of its variables and constraints.

    `nlp`: {"x": w, "p": P, "f": J, "g": g} (CasADi SX). `ix` (T+1, nx) and `iu` (T, nu) index w;
    `ig` (T+1, nx) indexes the equalities of g (row 0: x_0 = x0, row k+1: the defect of step k);
    `ih` (T, n_h) the collision inequalities h >= 0 on x_{k+1} (n_h = 0 without hard obstacles).
    `lbg`, `ubg`: the bounds of g.
    `rollout`: (x0[nx], U[nu, T], p) -> (X[nx, T+1], cost) — the same smooth step, single shooting.
    `overlap`: (X[nx, T+1], p) -> the smallest collision margin h over the stages 1..T and every active
    obstacle slot and ego circle [m^2] (< 0: an overlap), whether or not the NLP has `hard_obstacles`.
    `step`: the model's smooth step `(x, u, k, p) -> (x_next, cost)`; `layout` its parameter layout.
    """

    horizon: int
    n_params: int
    nlp: dict[str, Any]
    ix: np.ndarray
    iu: np.ndarray
    ig: np.ndarray
    ih: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    rollout: ca.Function
    overlap: ca.Function
    step: ca.Function
    layout: Any

    @property
    def n_h(self) -> int:
        """Collision constraints per stage."""
        return int(self.ih.shape[1])

    @property
    def n_w(self) -> int:
        return int(self.nlp["x"].numel())

    @property
    def n_g(self) -> int:
        return int(self.nlp["g"].numel())

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """w from states (T+1, nx) and inputs (T, nu)."""
        w = np.empty(self.n_w)
        w[self.ix], w[self.iu] = X, U
        return w

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States (T+1, nx) and inputs (T, nu) of w."""
        w = np.asarray(w, dtype=float).ravel()
        return w[self.ix], w[self.iu]

    def roll(self, x0: np.ndarray, U: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, float]:
        """States (T+1, nx) and smooth cost of the input sequence U (T, nu) from x0."""
        X, cost = self.rollout(x0, U.T, p)
        return np.asarray(X).T.copy(), float(cost)

    def min_overlap_margin(self, X: np.ndarray, p: np.ndarray) -> float:
        """The smallest collision margin of the trajectory X (T+1, nx) [m^2]; < 0: it overlaps an obstacle."""
        return float(self.overlap(X.T, p))


def _collision(x_next: ca.SX, k: int, p: ca.SX, layout: Any) -> list[ca.SX]:
    """h >= 0 per (obstacle slot, ego circle): squared centre distance minus squared radius sum."""
    veh, _, _, ctx = unpack_symbolic(p, layout)
    t_s = (k + 1) * ctx.dt_s  # obstacles predicted at constant velocity, as in the cost
    h = []
    for ox, oy, ovx, ovy, orad, active in ctx.obstacles:
        px, py = ox + ovx * t_s, oy + ovy * t_s
        for cx, cy in ego_circle_centres(x_next, veh):
            d2 = (cx - px) ** 2 + (cy - py) ** 2
            h.append(d2 - (veh.ego_radius_m + orad) ** 2 + (1 - active) * INACTIVE_SLACK_M2)
    return h


def transcribe(horizon: int, n_obstacles: int, n_path_segments: int,
               hard_obstacles: bool = True) -> Transcription:
    """Build the multiple-shooting NLP of horizon T on the smooth step of `model.build_step`."""
    sm = build_step(n_obstacles=n_obstacles, n_path_segments=n_path_segments, smooth=True)
    T, n_p = horizon, sm.layout.size
    xs = [ca.SX.sym(f"x{k}", NX) for k in range(T + 1)]
    us = [ca.SX.sym(f"u{k}", NU) for k in range(T)]
    x0, p = ca.SX.sym("x0", NX), ca.SX.sym("p", n_p)
    n_h = EGO_CIRCLES * n_obstacles if hard_obstacles else 0
    w, g, cost = [], [xs[0] - x0], 0
    ig, ih, row = [list(range(NX))], [], NX
    for k in range(T):
        x_next, c = sm.fn(xs[k], us[k], k, p)  # the model's own SX function, inlined symbolically
        w += [xs[k], us[k]]
        g.append(xs[k + 1] - x_next)
        ig.append(list(range(row, row + NX)))
        row += NX
        if n_h:  # stage-wise after the defect that defines x_{k+1} (FATROP's structure detection)
            g += _collision(xs[k + 1], k, p, sm.layout)
            ih.append(list(range(row, row + n_h)))
            row += n_h
        cost += c
    w.append(xs[T])
    stride = NX + NU
    ix = np.array([[k * stride + i for i in range(NX)] for k in range(T + 1)])
    iu = np.array([[k * stride + NX + i for i in range(NU)] for k in range(T)])
    ih_arr = np.array(ih, dtype=int).reshape(T if n_h else 0, n_h)
    lbg, ubg = np.zeros(row), np.zeros(row)
    ubg[ih_arr.ravel()] = np.inf
    nlp = {"x": ca.vertcat(*w), "p": ca.vertcat(x0, p), "f": cost, "g": ca.vertcat(*g)}

    # single shooting on the same step, for initial guesses, fallback plans and checks
    U = ca.SX.sym("U", NU, T)
    xk, traj, total = x0, [x0], 0
    for k in range(T):
        xk, c = sm.fn(xk, U[:, k], k, p)
        traj.append(xk)
        total += c
    rollout = ca.Function("nlp_rollout", [x0, U, p], [ca.horzcat(*traj), total], ["x0", "U", "p"],
                          ["X", "cost"])
    X = ca.SX.sym("X", NX, T + 1)
    margins = [m for k in range(T) for m in _collision(X[:, k + 1], k, p, sm.layout)]
    smallest = ca.mmin(ca.vertcat(*margins)) if margins else ca.SX(math.inf)
    overlap = ca.Function("nlp_overlap", [X, p], [smallest], ["X", "p"], ["margin"])
    return Transcription(T, n_p, nlp, ix, iu, np.array(ig), ih_arr, lbg, ubg, rollout, overlap, sm.fn,
                         sm.layout)


def stage_functions(tr: Transcription) -> list[ca.Function]:
    """The per-stage SX functions of the transcription's generated derivatives (`mmppi.nlp_derivatives`)."""
    def collision(x_next: ca.SX, k: ca.SX, p: ca.SX) -> list[ca.SX]:
        return _collision(x_next, k, p, tr.layout)

    return nlp_derivatives.stage_functions(tr.step, collision, tr.n_params, tr.n_h)


def generated_nlp(tr: Transcription, compiled: bool = True) -> tuple[dict[str, Any], dict[str, Any]]:
    """The NLP and its derivative options from the stage functions, compiled to C (`compiled`, cached in
    the build cache; needs gcc) or evaluated by CasADi (the same assembly, for checks without a compiler)."""
    fns = stage_functions(tr)
    if compiled:
        from codegen.external import compile_external

        table = compile_external(fns, "nlp_stage")
    else:
        table = {f.name(): f for f in fns}
    return nlp_derivatives.structured_nlp(tr.horizon, tr.n_params, tr.n_h, table)


def _finite_or_big(value: float) -> float:
    return value if math.isfinite(value) else 1e20


def make_solver(tr: Transcription, settings: Any) -> Any:
    """`nlpsol` of the transcription for `NLPSettings` (solver, iterations, tolerances, output); for
    "sqp-rti" the `mmppi.nlp_rti.RealTimeIteration` with the same call signature."""
    s = settings
    quiet = s.print_level == 0
    common = {"print_time": not quiet, "error_on_fail": False}
    if s.solver == "ipopt":
        nlp, derivatives = tr.nlp, {}
        if s.derivatives == "generated":
            nlp, derivatives = generated_nlp(tr)
        ipopt = {
            "max_iter": s.iterations, "tol": s.tol, "acceptable_tol": s.acceptable_tol,
            "max_wall_time": _finite_or_big(s.max_wall_time_s),
            "max_cpu_time": _finite_or_big(s.max_cpu_time_s),
            "print_level": s.print_level, "sb": "yes", "mu_strategy": s.mu_strategy,
        }
        if s.warm_start:
            # the shifted previous solution is close to the optimum: start with a small barrier parameter
            # and keep its iterates and multipliers off the bounds only by a little
            ipopt.update(warm_start_init_point="yes", mu_init=1e-4, warm_start_bound_push=1e-6,
                         warm_start_mult_bound_push=1e-6, warm_start_slack_bound_push=1e-6)
        return ca.nlpsol("nlp_mpc", "ipopt", nlp, {**common, **derivatives, "ipopt": ipopt})
    if s.solver == "sqp-rti":
        from mmppi.nlp_rti import RealTimeIteration

        fns = {f.name(): f for f in stage_functions(tr)}
        return RealTimeIteration(tr, fns, s.rti_hessian_floor, s.rti_slack_weight,
                                 compiled=s.derivatives == "generated")
    if s.solver == "fatrop":
        fatrop = {"max_iter": s.iterations, "tol": s.tol, "print_level": s.print_level}
        if s.warm_start:
            fatrop.update(warm_start_init_point=True, mu_init=1e-4)
        equality = [bool(e) for e in tr.ubg == 0]
        return ca.nlpsol("nlp_mpc", "fatrop", tr.nlp, {**common, "structure_detection": "auto",
                                                       "equality": equality, "fatrop": fatrop})
    raise ValueError(f"unknown solver {s.solver!r}")


__all__ = ["Transcription", "make_solver", "transcribe"]
