"""Axle forces of the single-track model: normal loads, longitudinal forces, Fiala lateral force (CasADi SX).

Everything here is written once, symbolically, and every controller backend evaluates these expressions.

* Normal loads: static distribution plus quasi-static longitudinal load transfer,
  F_zf = m (g l_r - a_x h) / L,  F_zr = m (g l_f + a_x h) / L  (floored at 5 % of the static load each, so
  an extreme a_x never gives a negative load).
* Longitudinal force: the commanded acceleration a_x is a force demand m a_x, split to the axles by the
  drive split (a_x >= 0) or the brake split (a_x < 0). Brakes cannot push a car backwards: the braking
  force fades as tanh(v_x / 0.5 m/s), so a braking prediction comes to rest instead of reversing.
* Fiala (brush) lateral force with friction-circle derating (Pacejka, "Tire and Vehicle Dynamics", 3rd ed.,
  sec. 3.2; Hindiyeh & Gerdes 2014 for the derated form):
      F_y,max = sqrt((mu F_z)^2 - F_x^2),   alpha_sl = atan(3 F_y,max / C_alpha),
      F_y = -C tan(a) + C^2/(3 F_y,max) |tan a| tan a - C^3/(27 F_y,max^2) tan^3 a    for |a| < alpha_sl,
      F_y = -F_y,max sign(a)                                                          otherwise.
  The square root's argument goes through a smooth max with 0, so |F_x| >= mu F_z gives a lateral force
  of about 1 % of mu F_z, finite and differentiable, never NaN.
"""

from __future__ import annotations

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
    """max(a, b) smoothed over a width eps (same unit as a, b): (a + b + sqrt((a - b)^2 + eps^2)) / 2."""
    return 0.5 * (a + b + ca.sqrt((a - b) ** 2 + eps**2))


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


def longitudinal_forces(ax_mps2: SX, vx_mps: SX, veh: VehicleParams) -> tuple[SX, SX]:
    """(F_xf, F_xr) [N] along the wheels from the acceleration demand a_x, split by drive/brake split."""
    braking = ax_mps2 < 0
    split_front = ca.if_else(braking, veh.brake_split_front, veh.drive_split_front)
    fade = ca.if_else(braking, ca.tanh(vx_mps / BRAKE_FADE_SPEED_MPS), 1.0)
    total = veh.mass_kg * ax_mps2 * fade
    return split_front * total, (1 - split_front) * total


def max_lateral_force(mu: SX, fz_n: SX, fx_n: SX) -> SX:
    """F_y,max = sqrt((mu F_z)^2 - F_x^2) [N], smoothly floored at ~0 when |F_x| >= mu F_z."""
    cap_sq = (mu * fz_n) ** 2
    return ca.sqrt(smooth_max(cap_sq - fx_n**2, 0.0, FRICTION_CIRCLE_SMOOTHING * cap_sq))


def fiala_lateral_force(alpha_rad: SX, c_alpha_npr: SX, fy_max_n: SX) -> SX:
    """Fiala lateral force [N] for slip angle alpha (sign convention F_y = -C alpha for small alpha)."""
    tan_a = ca.tan(alpha_rad)
    alpha_slide = ca.atan(3 * fy_max_n / c_alpha_npr)
    c, f = c_alpha_npr, fy_max_n
    cubic = -c * tan_a + c**2 / (3 * f) * ca.fabs(tan_a) * tan_a - c**3 / (27 * f**2) * tan_a**3
    return ca.if_else(ca.fabs(alpha_rad) < alpha_slide, cubic, -f * ca.sign(alpha_rad))
