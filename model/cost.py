"""Stage cost of the paper's eq. (4): named terms, each multiplied by its `CostWeights` entry.

`stage_terms` returns the *unweighted* value of every term in `TERMS` for one step; the stage cost is
sum_i w_i term_i, so a controller mode is a weight vector (`CostWeights`), never a copy of the cost.
The cost of step k is evaluated on the input u_k and on the state *after* the step, x_{k+1}, with the
obstacles predicted to time (k+1) dt.

| term             | value (unweighted)                                                            |
|------------------|-------------------------------------------------------------------------------|
| `contour`        | e_c^2 (contouring error, `model.path`)                                        |
| `lag`            | e_l^2 (lag error)                                                             |
| `velocity_slow`  | log cosh(min(e, 0)), e = vx - v_ref, evaluated overflow-free as                |
|                  | |e| + log1p(exp(-2|e|)) - ln 2                                                 |
| `velocity_fast`  | log cosh(max(e, 0)); the two halves sum to log cosh(vx - v_ref)               |
| `steer_rate`     | delta_rate^2                                                                  |
| `jerk`           | jerk^2                                                                        |
| `steer_limit`    | 1[|delta| > delta_max]                                                        |
| `accel_limit`    | 1[ax > ax_max] + 1[ax < ax_min]                                               |
| `sideslip_limit` | 1[|beta| > beta_max]                                                          |
| `yaw_rate_limit` | 1[|r| > min(r_max, mu g / vx_s)]  (steady-state yaw-rate bound, Beal & Gerdes) |
| `friction_limit` | sum over axles 1[|F_x| > s mu F_z], s = friction safety factor (0.95)         |
| `low_speed`      | 1[vx < v_min]                                                                 |
| `obstacle`       | sum over ego circles i, active obstacles j of min(g_ij - D_obs, 0)^2,         |
|                  | g_ij = |c_i - o_j(k+1)| - r_ego - r_j                                          |
| `road_edge`      | sum over the 4 body corners, both edges of min(g - D_edge, 0)^2, g the corner's |
|                  | gap to the edge (the true body rectangle, as the off-road metric judges it)   |

Indicators 1[g > 0] are exact steps (MPPI needs no gradient). With `smooth=True` each is replaced by the
logistic sigmoid(g / w) with the widths in `SMOOTH_WIDTHS` (for gradient-based solvers such as the NLP
baseline); the distance terms are already continuously differentiable and stay as they are.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca

from model.params import GRAVITY_MPS2, CostWeights, Limits, VehicleParams
from model.path import contouring_lag, lateral_offset, reference_point
from model.tyre import smooth_max
from model.vehicle import Input, State, sideslip_rad, slip_speed, stable_slip_speed_floor, tyre_state

SX = Any

TERMS: tuple[str, ...] = CostWeights.field_names()

#: Transition widths of the smooth indicator counterparts, in the unit of each violation g.
SMOOTH_WIDTHS = {
    "steer_limit": 0.01,  # rad
    "accel_limit": 0.1,  # m/s^2
    "sideslip_limit": 0.005,  # rad
    "yaw_rate_limit": 0.01,  # rad/s
    "friction_limit": 0.01,  # fraction of mu F_z
    "low_speed": 0.1,  # m/s
}


#: Width [m] of the smooth min in the smooth road-edge term (the four body corners enter and leave the band
#: one by one; with the exact min IPOPT hit its time limit in 40 % of the steps of a double lane change).
SMOOTH_EDGE_WIDTH_M = 0.05


@dataclass(frozen=True)
class CostContext:
    """Everything the stage cost reads besides (x, u, k): symbolic views of the blocks of `p`."""

    vehicle: VehicleParams
    limits: Limits
    v_ref_mps: SX
    dt_s: SX
    left_edge_m: SX
    right_edge_m: SX
    path_segments: list[list[SX]]
    obstacles: list[list[SX]]  # rows [x, y, vx, vy, radius, active]


def log_cosh(e: SX) -> SX:
    """log(cosh(e)) without overflow: |e| + log1p(exp(-2|e|)) - ln 2."""
    a = ca.fabs(e)
    return a + ca.log1p(ca.exp(-2.0 * a)) - math.log(2.0)


def _indicator(g: SX, term: str, smooth: bool) -> SX:
    """1[g > 0], or its logistic counterpart sigmoid(g / w) when smooth."""
    if smooth:
        return 0.5 * (1.0 + ca.tanh(0.5 * g / SMOOTH_WIDTHS[term]))
    return ca.if_else(g > 0, 1.0, 0.0)


def ego_circle_centres(x: SX, veh: VehicleParams) -> list[tuple[SX, SX]]:
    """World positions of the ego collision circles (front first, `VehicleParams.ego_circle_offsets_m`)."""
    cx, cy, psi = x[State.X], x[State.Y], x[State.PSI]
    c, s = ca.cos(psi), ca.sin(psi)
    return [(cx + off * c, cy + off * s) for off in veh.ego_circle_offsets_m]


def body_corner_offsets(x: SX, veh: VehicleParams, ref: tuple[SX, SX, SX]) -> list[SX]:
    """Lateral offsets from the path [m] of the four body corners (left positive).

    A corner at body-frame (a, b) from the CoG is at d + a sin(psi - phi) + b cos(psi - phi), d the CoG's
    offset and phi the path angle at the reference point: exact on a straight path; on an arc of curvature
    k the corner's own reference point differs, an error of about k a^2 / 2 (2 cm at a = 2.3 m, R = 150 m).
    """
    d = lateral_offset(x[State.X], x[State.Y], ref)
    rel = x[State.PSI] - ref[2]
    s, c = ca.sin(rel), ca.cos(rel)
    return [d + a * s + b * c for a, b in veh.body_corners_m]


def stage_terms(x_next: SX, u: SX, k: SX, ctx: CostContext, smooth: bool = False) -> dict[str, SX]:
    """Unweighted value of every term in `TERMS` for step k (input u_k, state after the step x_next)."""
    veh, lim = ctx.vehicle, ctx.limits
    vx, r, delta, ax = x_next[State.VX], x_next[State.R], x_next[State.DELTA], x_next[State.AX]
    ref = reference_point(x_next[State.THETA], ctx.path_segments)
    e_c, e_l = contouring_lag(x_next[State.X], x_next[State.Y], ref)
    floor = stable_slip_speed_floor(veh, ctx.dt_s)
    tyres = tyre_state(x_next, veh, floor)
    t_s = (k + 1) * ctx.dt_s
    yaw_cap = ca.fmin(lim.max_yaw_rate_radps, veh.mu * GRAVITY_MPS2 / slip_speed(vx, floor))

    def friction_violation(fx: SX, fz: SX) -> SX:
        return ca.fabs(fx) / (veh.mu * fz) - lim.friction_safety

    ind = {
        "steer_limit": [ca.fabs(delta) - lim.max_steer_rad],
        "accel_limit": [ax - lim.max_accel_mps2, lim.min_accel_mps2 - ax],
        # the step indicator compares tangents (same result, no atan); the smooth one needs the angle
        "sideslip_limit": [ca.fabs(sideslip_rad(x_next, floor)) - lim.max_sideslip_rad if smooth else
                           ca.fabs(x_next[State.VY] / slip_speed(vx, floor)) - ca.tan(lim.max_sideslip_rad)],
        "yaw_rate_limit": [ca.fabs(r) - yaw_cap],
        "friction_limit": [friction_violation(tyres.fx_front_n, tyres.fz_front_n),
                           friction_violation(tyres.fx_rear_n, tyres.fz_rear_n)],
        "low_speed": [lim.min_speed_mps - vx],
    }
    terms = {name: sum(_indicator(g, name, smooth) for g in gs) for name, gs in ind.items()}

    centres = ego_circle_centres(x_next, veh)
    obstacle = 0.0
    for ox, oy, ovx, ovy, orad, active in ctx.obstacles:
        px, py = ox + ovx * t_s, oy + ovy * t_s
        for cx, cy in centres:
            gap = ca.sqrt((cx - px) ** 2 + (cy - py) ** 2) - veh.ego_radius_m - orad
            obstacle += ca.if_else(active > 0.5, ca.fmin(gap - lim.safe_dist_obstacle_m, 0.0) ** 2, 0.0)
    edge = 0.0
    for d in body_corner_offsets(x_next, veh, ref):
        for gap in (ctx.left_edge_m - d, d - ctx.right_edge_m):
            inside = gap - lim.safe_dist_edge_m
            # smooth: a smooth min, so that the NLP's Hessian has no jump where a corner enters the band
            edge += (-smooth_max(-inside, 0.0, SMOOTH_EDGE_WIDTH_M) if smooth else ca.fmin(inside, 0.0)) ** 2

    terms.update(
        contour=e_c**2,
        lag=e_l**2,
        velocity_slow=log_cosh(ca.fmin(vx - ctx.v_ref_mps, 0.0)),
        velocity_fast=log_cosh(ca.fmax(vx - ctx.v_ref_mps, 0.0)),
        steer_rate=u[Input.DELTA_RATE] ** 2,
        jerk=u[Input.JERK] ** 2,
        obstacle=obstacle,
        road_edge=edge,
    )
    missing = [name for name in TERMS if name not in terms]
    if missing:  # a CostWeights field added without its value (docs/extending.md, recipe 1, step 3)
        raise KeyError(f"CostWeights field(s) {missing} have no value in stage_terms (model/cost.py): add "
                       "each to terms.update(...) there, or to the indicator dict `ind`")
    return {name: terms[name] for name in TERMS}


def weighted_terms(terms: dict[str, SX], weights: CostWeights) -> list[SX]:
    """[w_i term_i] in `TERMS` order."""
    return [getattr(weights, name) * terms[name] for name in TERMS]
