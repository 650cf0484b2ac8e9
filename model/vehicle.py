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

Low speed: the floored slip angles alone would let a car at rest with its wheels steered turn and slide (a
front force C_f d with nothing to balance it: 111 deg of yaw in 2.5 s at d = 0.3) and over-predict the yaw
rate below v_floor (2.25x a kinematic bicycle's at 3 m/s). So vy', r' and the lateral forces' share of vx'
are blended, with lambda = smoothstep((|v| - 1 m/s) / (v_floor - 1 m/s)) of the speed |v| (a car sliding
sideways is dynamic), between the dynamic model above and a kinematic bicycle below (Kabzan et al., RA-L
2019): r and vy relax, their accelerations saturated smoothly at mu g and mu m g max(l_f, l_r) / I_z
(friction allows no more), with time constant
`KINEMATIC_RELAX_S` (at least dt) to r_kin = vx tan d / (l_f + l_r) and vy_kin = l_r r_kin (at rest:
to 0). The relaxation keeps RK2 stable (dt / tau = 0.5 at dt = 0.05 s) and pulls a state that arrives at
low speed with the wrong vy, r onto the kinematic one. The steer angle seen by the tyre is clamped to
+-`TYRE_STEER_LIMIT_RAD` (beyond pi/2 the front force would flip sign).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import casadi as ca

from model.params import GRAVITY_MPS2, VehicleParams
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
#: Below this speed [m/s] the model is the kinematic bicycle alone; it blends into the dynamic model
#: up to the slip-speed floor (module docstring).
KINEMATIC_SPEED_MPS = 1.0
#: Time constant [s] with which vy and r relax onto the kinematic bicycle's at low speed.
KINEMATIC_RELAX_S = 0.1
#: The tyre's steer angle is clamped to this [rad] (the front force's formula flips sign at pi/2).
TYRE_STEER_LIMIT_RAD = 1.4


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
    delta, ax = tyre_steer_rad(x[State.DELTA]), x[State.AX]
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


def tyre_steer_rad(delta_rad: SX) -> SX:
    """The steer angle the tyre model sees: clamped to +-`TYRE_STEER_LIMIT_RAD`."""
    return ca.fmin(ca.fmax(delta_rad, -TYRE_STEER_LIMIT_RAD), TYRE_STEER_LIMIT_RAD)


def dynamic_share(vx_mps: SX, floor_mps: SX) -> SX:
    """lambda in [0, 1]: the dynamic model's share of vy', r' (0 below `KINEMATIC_SPEED_MPS`, 1 from the
    slip-speed floor on, at least 0.5 m/s later; a C1 smoothstep between)."""
    width = ca.fmax(floor_mps - KINEMATIC_SPEED_MPS, 0.5)  # the floor's minimum is 1 m/s: no 0 / 0
    s = ca.fmin(ca.fmax((vx_mps - KINEMATIC_SPEED_MPS) / width, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def dynamics(x: SX, u: SX, veh: VehicleParams, floor_mps: SX = SLIP_SPEED_FLOOR_MPS,
             relax_s: SX = KINEMATIC_RELAX_S) -> SX:
    """Continuous-time state derivative x' = f(x, u) (SX column of `NX`): the single-track model, blended
    into a kinematic bicycle at low speed (module docstring; vy, r relax onto it with `relax_s`)."""
    psi, vx, vy, r = x[State.PSI], x[State.VX], x[State.VY], x[State.R]
    delta = tyre_steer_rad(x[State.DELTA])
    t = tyre_state(x, veh, floor_mps)
    cos_d, sin_d = ca.cos(delta), ca.sin(delta)
    front_lat = t.fx_front_n * sin_d + t.fy_front_n * cos_d
    drag = veh.drag_coeff_kgpm * vx * ca.fabs(vx)
    lam = dynamic_share(ca.sqrt(vx**2 + vy**2 + PATH_SPEED_EPS_MPS**2), floor_mps)  # a car sliding sideways
    # is dynamic (its tyres decide), only a slow one is kinematic
    # the lateral forces' (and the yaw coupling's) part of vx', weighted with the dynamic model
    lateral_lon = -t.fy_front_n * sin_d / veh.mass_kg + vy * r
    r_kin = vx * sin_d / (cos_d * veh.wheelbase_m)
    vy_kin = veh.lr_m * r_kin
    cos_p, sin_p = ca.cos(psi), ca.sin(psi)
    xdot = [None] * NX
    xdot[State.X] = vx * cos_p - vy * sin_p
    xdot[State.Y] = vx * sin_p + vy * cos_p
    xdot[State.PSI] = r
    xdot[State.VX] = (t.fx_front_n * cos_d + t.fx_rear_n - drag) / veh.mass_kg + lam * lateral_lon
    # the relaxation's accelerations within what friction gives: mu g laterally, mu m g l / I_z in yaw
    lat_max = veh.mu * GRAVITY_MPS2
    yaw_max = lat_max * veh.mass_kg * ca.fmax(veh.lf_m, veh.lr_m) / veh.yaw_inertia_kgm2
    xdot[State.VY] = (lam * ((front_lat + t.fy_rear_n) / veh.mass_kg - vx * r)
                      + (1.0 - lam) * lat_max * ca.tanh((vy_kin - vy) / (relax_s * lat_max)))
    xdot[State.R] = (lam * (veh.lf_m * front_lat - veh.lr_m * t.fy_rear_n) / veh.yaw_inertia_kgm2
                     + (1.0 - lam) * yaw_max * ca.tanh((r_kin - r) / (relax_s * yaw_max)))
    xdot[State.THETA] = ca.sqrt(vx**2 + vy**2 + PATH_SPEED_EPS_MPS**2)
    xdot[State.DELTA] = u[Input.DELTA_RATE]
    xdot[State.AX] = u[Input.JERK]
    return ca.vertcat(*xdot)


def rk2_step(x: SX, u: SX, dt_s: SX, veh: VehicleParams) -> SX:
    """One explicit-midpoint (RK2) step of length dt_s with the input held: x + dt f(x + dt/2 f(x, u), u).

    The slip-speed floor is `stable_slip_speed_floor(veh, dt_s)` (see the module docstring), and the
    kinematic relaxation's time constant at least dt_s (RK2 on -x / tau is stable for dt / tau <= 2)."""
    floor, relax = stable_slip_speed_floor(veh, dt_s), ca.fmax(KINEMATIC_RELAX_S, dt_s)
    k1 = dynamics(x, u, veh, floor, relax)
    k2 = dynamics(x + 0.5 * dt_s * k1, u, veh, floor, relax)
    return x + dt_s * k2


def sideslip_rad(x: SX, floor_mps: SX = SLIP_SPEED_FLOOR_MPS) -> SX:
    """Body sideslip angle beta = atan(vy / vx_s) [rad] (same speed floor as the slip angles)."""
    return ca.atan(x[State.VY] / slip_speed(x[State.VX], floor_mps))


def dynamics_function(veh: VehicleParams | None = None) -> ca.Function:
    """Numeric convenience: `f(x, u) -> x'` for fixed vehicle parameters (tests, demos)."""
    veh = veh or VehicleParams()
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", NU)
    return ca.Function("dynamics", [x, u], [dynamics(x, u, veh)], ["x", "u"], ["xdot"])
