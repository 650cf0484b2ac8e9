"""Nonlinear single-track prediction model (CasADi SX) and its RK2 discretisation.

States `State` = [X, Y, psi, vx, vy, r, theta, delta, ax], inputs `Input` = [delta_rate, jerk]. Body-frame
equations (the paper's eq. 3 with aerodynamic drag; Rajamani, "Vehicle Dynamics and Control", ch. 2):

    X'     = vx cos psi - vy sin psi              Y'  = vx sin psi + vy cos psi        psi' = r
    vx'    = (F_xf cos d - F_yf sin d + F_xr - c_d vx |vx|) / m + vy r
    vy'    = (F_xf sin d + F_yf cos d + F_yr) / m - vx r
    r'     = (l_f (F_xf sin d + F_yf cos d) - l_r F_yr) / I_z
    theta' = sqrt(vx^2 + vy^2 + eps^2)  (travelled distance; eps = 1 mm/s keeps it differentiable at rest)
    d'     = delta_rate                           ax' = jerk

Slip angles a_f = atan((vy + l_f r) / vx_s) - d, a_r = atan((vy - l_r r) / vx_s) use a smooth lower bound
vx_s = smooth_max(vx, v_floor) of the speed, so the model is finite at standstill and when reversing.
Forces come from `model.tyre`.

Why v_floor depends on dt: the linear tyre gives the lateral and yaw modes eigenvalues of about
-(C_f + C_r) / (m vx) and -(l_f^2 C_f + l_r^2 C_r) / (I_z vx); explicit RK2 is stable only for
|lambda dt| <= 2.
For the default car and dt = 0.05 s that needs vx >= 5.4 m/s, so below it the step would chatter (bounded
by the tyre saturation, but meaningless). `stable_slip_speed_floor` sets v_floor = dt |lambda| vx / 1.6
(margin 0.8 of the bound), at least 1 m/s: 6.8 m/s for the default car at dt = 0.05 s. Above ~2 v_floor the
model is the plain single-track model (error < 0.1 %); below it the slip angles are under-estimated on
purpose (a standard low-speed regularisation), which keeps a braking-to-stop prediction smooth.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import casadi as ca

from model.params import VehicleParams
from model.tyre import (
    fiala_from_slope,
    longitudinal_forces,
    max_lateral_force,
    normal_loads,
    smooth_max,
)

SX = Any


class State(IntEnum):
    """Index of each prediction state (units: m, m, rad, m/s, m/s, rad/s, m, rad, m/s^2)."""

    X = 0
    Y = 1
    PSI = 2
    VX = 3
    VY = 4
    R = 5
    THETA = 6
    DELTA = 7
    AX = 8


class Input(IntEnum):
    """Index of each input: steering rate [rad/s], longitudinal jerk [m/s^3]."""

    DELTA_RATE = 0
    JERK = 1


NX = len(State)
NU = len(Input)

#: Minimum of the speed floor used in slip angles [m/s], and the width of its smooth max [m/s].
SLIP_SPEED_FLOOR_MPS = 1.0
SLIP_SPEED_SMOOTHING_MPS = 0.5
#: Fraction of the explicit-RK2 stability bound |lambda dt| <= 2 that the floor keeps to.
RK2_STABILITY_MARGIN = 0.8
#: Regularisation of theta' = |v| at rest [m/s].
PATH_SPEED_EPS_MPS = 1e-3


@dataclass(frozen=True)
class TyreState:
    """Per-axle quantities at one state, for dynamics, cost and logging (all SX)."""

    alpha_front_rad: SX
    alpha_rear_rad: SX
    fx_front_n: SX
    fx_rear_n: SX
    fy_front_n: SX
    fy_rear_n: SX
    fz_front_n: SX
    fz_rear_n: SX


def stable_slip_speed_floor(veh: VehicleParams, dt_s: SX) -> SX:
    """Speed floor [m/s] below which the linear tyre modes would be unstable for RK2 with step dt_s."""
    lateral = (veh.cornering_stiffness_front_npr + veh.cornering_stiffness_rear_npr) / veh.mass_kg
    yaw = (veh.lf_m**2 * veh.cornering_stiffness_front_npr
           + veh.lr_m**2 * veh.cornering_stiffness_rear_npr) / veh.yaw_inertia_kgm2
    return ca.fmax(SLIP_SPEED_FLOOR_MPS, dt_s * ca.fmax(lateral, yaw) / (2.0 * RK2_STABILITY_MARGIN))


def slip_speed(vx_mps: SX, floor_mps: SX = SLIP_SPEED_FLOOR_MPS) -> SX:
    """Smooth lower bound of vx used in the slip angles [m/s]."""
    return smooth_max(vx_mps, floor_mps, SLIP_SPEED_SMOOTHING_MPS)


def tyre_state(x: SX, veh: VehicleParams, floor_mps: SX = SLIP_SPEED_FLOOR_MPS) -> TyreState:
    """Slip angles and axle forces at state x (vector of `NX`), slip speed floored at floor_mps."""
    vx, vy, r = x[State.VX], x[State.VY], x[State.R]
    delta, ax = x[State.DELTA], x[State.AX]
    vxs = slip_speed(vx, floor_mps)
    slope_f, slope_r = (vy + veh.lf_m * r) / vxs, (vy - veh.lr_m * r) / vxs
    alpha_f, alpha_r = ca.atan(slope_f) - delta, ca.atan(slope_r)  # for logging; not used by the forces
    loads = normal_loads(ax, veh)
    fxf, fxr = longitudinal_forces(ax, vx, veh, loads)
    # same as fiala_lateral_force(alpha_f, ...), without atan/tan (see fiala_from_slope)
    fyf = fiala_from_slope(slope_f, delta, veh.cornering_stiffness_front_npr,
                           max_lateral_force(veh.mu, loads.front_n, fxf))
    fyr = fiala_from_slope(slope_r, 0.0, veh.cornering_stiffness_rear_npr,
                           max_lateral_force(veh.mu, loads.rear_n, fxr))
    return TyreState(alpha_f, alpha_r, fxf, fxr, fyf, fyr, loads.front_n, loads.rear_n)


def dynamics(x: SX, u: SX, veh: VehicleParams, floor_mps: SX = SLIP_SPEED_FLOOR_MPS) -> SX:
    """Continuous-time state derivative x' = f(x, u) (SX column of `NX`)."""
    psi, vx, vy, r = x[State.PSI], x[State.VX], x[State.VY], x[State.R]
    delta = x[State.DELTA]
    t = tyre_state(x, veh, floor_mps)
    cos_d, sin_d = ca.cos(delta), ca.sin(delta)
    front_lat = t.fx_front_n * sin_d + t.fy_front_n * cos_d
    front_lon = t.fx_front_n * cos_d - t.fy_front_n * sin_d
    drag = veh.drag_coeff_kgpm * vx * ca.fabs(vx)
    cos_p, sin_p = ca.cos(psi), ca.sin(psi)
    xdot = [None] * NX
    xdot[State.X] = vx * cos_p - vy * sin_p
    xdot[State.Y] = vx * sin_p + vy * cos_p
    xdot[State.PSI] = r
    xdot[State.VX] = (front_lon + t.fx_rear_n - drag) / veh.mass_kg + vy * r
    xdot[State.VY] = (front_lat + t.fy_rear_n) / veh.mass_kg - vx * r
    xdot[State.R] = (veh.lf_m * front_lat - veh.lr_m * t.fy_rear_n) / veh.yaw_inertia_kgm2
    xdot[State.THETA] = ca.sqrt(vx**2 + vy**2 + PATH_SPEED_EPS_MPS**2)
    xdot[State.DELTA] = u[Input.DELTA_RATE]
    xdot[State.AX] = u[Input.JERK]
    return ca.vertcat(*xdot)


def rk2_step(x: SX, u: SX, dt_s: SX, veh: VehicleParams) -> SX:
    """One explicit-midpoint (RK2) step of length dt_s with the input held: x + dt f(x + dt/2 f(x, u), u).

    The slip-speed floor is `stable_slip_speed_floor(veh, dt_s)` (see the module docstring)."""
    floor = stable_slip_speed_floor(veh, dt_s)
    k1 = dynamics(x, u, veh, floor)
    k2 = dynamics(x + 0.5 * dt_s * k1, u, veh, floor)
    return x + dt_s * k2


def sideslip_rad(x: SX, floor_mps: SX = SLIP_SPEED_FLOOR_MPS) -> SX:
    """Body sideslip angle beta = atan(vy / vx_s) [rad] (same speed floor as the slip angles)."""
    return ca.atan(x[State.VY] / slip_speed(x[State.VX], floor_mps))


def dynamics_function(veh: VehicleParams | None = None) -> ca.Function:
    """Numeric convenience: `f(x, u) -> x'` for fixed vehicle parameters (tests, demos)."""
    veh = veh or VehicleParams()
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    return ca.Function("dynamics", [x, u], [dynamics(x, u, veh)], ["x", "u"], ["xdot"])
