"""Axle forces of the single-track model: normal loads, longitudinal forces, Fiala lateral force (CasADi SX).

Everything here is written once, symbolically, and every controller backend evaluates these expressions.

* Normal loads: static distribution plus quasi-static longitudinal load transfer,
  F_zf = m (g l_r - a_x h) / L,  F_zr = m (g l_f + a_x h) / L  (floored at 5 % of the static load each, so
  an extreme a_x never gives a negative load).
* Longitudinal force: the commanded acceleration a_x is a force demand m a_x, split to the axles by the
  drive split (a_x >= 0) or the brake split (a_x < 0; a fixed share blended with the load-proportional
  share of an ideal EBD by `brake_ebd`). Brakes cannot push a car backwards: the braking
  force fades as tanh(v_x / 0.5 m/s), so a braking prediction comes to rest instead of reversing.
* Fiala (brush) lateral force with friction-circle derating (Pacejka, "Tire and Vehicle Dynamics", 3rd ed.,
  sec. 3.2; Hindiyeh & Gerdes 2014 for the derated form):
      F_y,max = sqrt((mu F_z)^2 - F_x^2),   alpha_sl = atan(3 F_y,max / C_alpha),
      F_y = -C tan(a) + C^2/(3 F_y,max) |tan a| tan a - C^3/(27 F_y,max^2) tan^3 a    for |a| < alpha_sl,
      F_y = -F_y,max sign(a)                                                          otherwise,
  evaluated as -F_y,max sign(a) w (3 - 3w + w^2) with w = min(C |tan a| / 3F, 1) (same function, no
  branch, accurate in float32).
  The square root's argument goes through a smooth max with 0, so |F_x| >= mu F_z gives a lateral force
  of about 0.7 % of mu F_z, finite and differentiable, never NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca

from model.params import GRAVITY_MPS2, VehicleParams

SX = Any  # CasADi SX expression (or a float)

#: Speed scale of the braking-force fade at standstill [m/s].
BRAKE_FADE_SPEED_MPS = 0.5
#: Minimum normal load as a fraction of the static axle load.
MIN_LOAD_FRACTION = 0.05
#: Width of the smooth max in F_y,max, relative to (mu F_z)^2: F_y,max(|F_x| = mu F_z) ~ 0.7 % mu F_z.
FRICTION_CIRCLE_SMOOTHING = 1e-4


def smooth_max(a: SX, b: SX, eps: SX) -> SX:
    """max(a, b) smoothed over a width eps (same unit as a, b): (a + b + sqrt((a - b)^2 + eps^2)) / 2.

    Evaluated as max(a, b) + eps^2 / (2 (sqrt(d^2 + eps^2) + |d|)), d = a - b: the same value without the
    cancellation of the textbook form when a << b (which left float32 kernels with errors of ~|a| 1e-7).
    """
    d = a - b
    return ca.fmax(a, b) + 0.5 * eps**2 / (ca.sqrt(d**2 + eps**2) + ca.fabs(d))


@dataclass(frozen=True)
class AxleLoads:
    front_n: SX
    rear_n: SX


def normal_loads(ax_mps2: SX, veh: VehicleParams) -> AxleLoads:
    """Axle normal loads [N] with longitudinal load transfer a_x h / L."""
    length = veh.lf_m + veh.lr_m
    static_f = veh.mass_kg * GRAVITY_MPS2 * veh.lr_m / length
    static_r = veh.mass_kg * GRAVITY_MPS2 * veh.lf_m / length
    transfer = veh.mass_kg * ax_mps2 * veh.cog_height_m / length
    return AxleLoads(
        front_n=ca.fmax(static_f - transfer, MIN_LOAD_FRACTION * static_f),
        rear_n=ca.fmax(static_r + transfer, MIN_LOAD_FRACTION * static_r),
    )


def longitudinal_forces(ax_mps2: SX, vx_mps: SX, veh: VehicleParams, loads: AxleLoads) -> tuple[SX, SX]:
    """(F_xf, F_xr) [N] along the wheels from the acceleration demand a_x, split by drive/brake split.

    Braking share of the front axle: (1 - e) b + e F_zf / (F_zf + F_zr), e = `brake_ebd`, b the fixed split.
    """
    braking = ax_mps2 < 0
    ebd_share = loads.front_n / (loads.front_n + loads.rear_n)
    brake_front = (1 - veh.brake_ebd) * veh.brake_split_front + veh.brake_ebd * ebd_share
    split_front = ca.if_else(braking, brake_front, veh.drive_split_front)
    fade = ca.if_else(braking, ca.tanh(vx_mps / BRAKE_FADE_SPEED_MPS), 1.0)
    total = veh.mass_kg * ax_mps2 * fade
    return split_front * total, (1 - split_front) * total


def max_lateral_force(mu: SX, fz_n: SX, fx_n: SX) -> SX:
    """F_y,max = sqrt((mu F_z)^2 - F_x^2) [N], smoothly floored at ~0 when |F_x| >= mu F_z."""
    cap_sq = (mu * fz_n) ** 2
    return ca.sqrt(smooth_max(cap_sq - fx_n**2, 0.0, FRICTION_CIRCLE_SMOOTHING * cap_sq))


def fiala_from_slope(slope: SX, steer_rad: SX, c_alpha_npr: SX, fy_max_n: SX) -> SX:
    """`fiala_lateral_force` of alpha = atan(slope) - steer, without evaluating atan or tan(alpha).

    tan(atan(z) - d) = (z - tan d) / (1 + z tan d), whose denominator changes sign exactly where alpha
    crosses +-pi/2 (for |d| < pi/2); there alpha has the sign of z. Saves two of the three transcendental
    calls per axle (none at all for an unsteered axle, steer 0) — same values up to rounding.
    """
    t = ca.tan(steer_rad)
    num, den = slope - t, 1 + slope * t
    beyond = den <= 0
    tan_a = num / ca.if_else(beyond, 1.0, den)
    w = ca.if_else(beyond, 1.0, ca.fmin(c_alpha_npr * ca.fabs(tan_a) / (3 * fy_max_n), 1.0))
    sign = ca.if_else(beyond, ca.sign(slope), ca.sign(num))
    return -fy_max_n * sign * (w * (3.0 + w * (w - 3.0)))


def fiala_lateral_force(alpha_rad: SX, c_alpha_npr: SX, fy_max_n: SX) -> SX:
    """Fiala lateral force [N] for slip angle alpha (sign convention F_y = -C alpha for small alpha).

    With w = min(C |tan a| / (3 F_y,max), 1) the cubic and the saturation are one expression,
    F_y = -F_y,max sign(a) w (3 - 3 w + w^2): expanding gives the textbook cubic
    -C tan a + C^2/(3F) |tan a| tan a - C^3/(27 F^2) tan^3 a for w < 1 (|a| < alpha_sl) and -F sign(a)
    at w = 1. In this Horner form the rounding error stays a few ulp for every w (the textbook form
    cancels terms of size 3F near the slide angle, 1 - (1 - w)^3 cancels near w = 0), and there is no
    branch. |a| >= pi/2 (reversing) counts as sliding.
    """
    w = ca.fmin(c_alpha_npr * ca.fabs(ca.tan(alpha_rad)) / (3 * fy_max_n), 1.0)
    w = ca.if_else(ca.fabs(alpha_rad) < 0.5 * math.pi, w, 1.0)
    return -fy_max_n * ca.sign(alpha_rad) * (w * (3.0 + w * (w - 3.0)))
