"""The analytical evasive ("wary") manoeuvre: the mean of Multi-Modal MPPI's evasive mode.

After the "wary" evasive manoeuvre of Fors, Olofsson and Nielsen (IEEE T-IV 2020), which splits the
friction budget between the lateral and the longitudinal direction:

1. Friction budget a = s mu g (s = friction safety). The lateral part is a_y <= c a (c = lateral_share,
   0.8); the rest of the friction circle, a_x = -sqrt(a^2 - (c a)^2) (= -0.6 a), brakes -- at most as
   hard as both axles bear while cornering at c a (`braking_limit_mps2` with the lateral load: braking
   unloads the rear axle, and the full remainder would spin the car; it is about -0.3 g at mu = 1).
2. Side (`plan_swerve`): the lateral offsets (path frame) that clear the obstacle by r_obs + r_ego + D_obs
   on its left and on its right, clipped to the road (edges minus half the body width and D_edge); the
   side with more free road is taken. Other obstacle rows whose clearance band overlaps the critical one's,
   along the path and sideways, widen the blocked band (the circles of one long box across the lane, or
   two cars side by side): the swerve clears all of them.
3. Lateral profile (`swerve_to`, `lateral_bang_bang`): the path-frame lateral offset is a double
   integrator e'' = a_y, |a_y| <= c a; from the current offset and lateral speed, the time-optimal
   (bang-bang, one switch) profile brings it to the target with zero lateral speed. Time-optimal from any
   state, the profile replanned at the next control step continues the same manoeuvre (a profile that
   restarted from rest at every replanning, such as one period of a sine, would never get going). After it
   the car drives straight in the new lateral position.
4. Steering (`swerve_inputs`): the heading relative to the path follows from the lateral speed,
   psi_rel = asin(e' / v); its rate r gives the single-track steady-state steer angle
   d = (L + K_us v^2) r / v, K_us = m (l_r / C_f - l_f / C_r) / L, v(t) from the braking profile. The car
   answers with a lag (its yaw response, tau = m v / (C_f + C_r) = 0.13 s at 100 km/h), and a profile flown
   without compensating it overshoots its target and keeps a heading at the end: the steer angle is taken
   for r + tau r' (first-order inversion of the lag).
   The steer rate tracks d(t) within the steer-rate limit; the jerk reaches a_x as fast as the jerk limit
   allows.

The analytical sequence is only the mean of the mode's samples: MPPI perturbs and re-weights it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mmppi.modes import braking_limit_mps2, ego_velocity, jerk_to
from model.params import GRAVITY_MPS2, Limits, VehicleParams
from model.path import ReferencePath
from model.vehicle import NU, Input, State


@dataclass(frozen=True)
class Swerve:
    """One planned lateral move (for the mode mean, logging and plots)."""

    lateral_shift_m: float  # signed, left positive: target offset minus the ego's current offset
    lateral_accel_mps2: float  # |a_y| of the bang-bang profile (c a)
    longitudinal_accel_mps2: float  # braking with the friction the swerve leaves (< 0)
    first_sign: float  # sign of a_y in the first phase
    switch_s: float  # duration of the first phase
    duration_s: float  # until the target is reached with zero lateral speed
    lateral_speed_mps: float  # at the start


def lateral_bang_bang(error_m: float, speed_mps: float, accel_mps2: float,
                      lag_s: float = 0.0) -> tuple[float, float, float]:
    """Time-optimal |a| <= accel control of a double integrator from (error, speed) to (0, 0).

    With `lag_s` the switch comes earlier, computed from the state the lateral motion reaches after the lag
    (e + v lag): the car's response lag would otherwise carry it past the target (a bang-bang law with a
    delay overshoots).

    Returns (sign of the first phase, its duration t1, the second phase's duration t2); the second phase
    has the opposite sign. Switching function sigma = e + v |v| / (2 a): sigma > 0 first decelerates
    (a = -accel), sigma < 0 accelerates. For sigma > 0 the first phase lasts
    t1 = (v + sqrt(v^2 / 2 + a e)) / a and ends on the switching curve, from where t2 = |v(t1)| / a brings
    both to zero.
    """
    if accel_mps2 <= 0:
        return 0.0, 0.0, 0.0
    error_m = error_m + speed_mps * lag_s
    sigma = error_m + speed_mps * abs(speed_mps) / (2 * accel_mps2)
    sign = -1.0 if sigma > 0 else 1.0 if sigma < 0 else -math.copysign(1.0, speed_mps) if speed_mps else 0.0
    if sign == 0.0:
        return 0.0, 0.0, 0.0
    e, v = -sign * error_m, -sign * speed_mps  # mirrored to the sigma > 0 case (first phase -accel)
    t1 = max((v + math.sqrt(max(0.5 * v * v + accel_mps2 * e, 0.0))) / accel_mps2, 0.0)
    return sign, t1, abs(v - accel_mps2 * t1) / accel_mps2


def lateral_room_m(path: ReferencePath, veh: VehicleParams, lim: Limits) -> tuple[float, float]:
    """(lowest, highest) lateral offset [m] of the CoG that keeps the body D_edge inside both road edges."""
    half = 0.5 * veh.body_width_m + lim.safe_dist_edge_m
    return path.right_edge_m + half, path.left_edge_m - half


def blocked_band_m(x: np.ndarray, obstacle: np.ndarray, path: ReferencePath, veh: VehicleParams, lim: Limits,
                   others: np.ndarray | None = None) -> tuple[float, float]:
    """(right, left) lateral offsets [m, path frame at the ego] that clear `obstacle` by r_obs + r_ego +
    D_obs, widened by every row of `others` whose clearance disc overlaps the band grown so far (their
    along-path spans overlap the critical row's, their lateral spans touch the band)."""
    xr, yr, phi = (float(v) for v in path.point(float(x[State.THETA])))
    tangent, normal = np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])
    margin = veh.ego_radius_m + lim.safe_dist_obstacle_m
    rows = np.asarray(obstacle, float).reshape(1, 5)
    if others is not None and len(others):
        rows = np.vstack([rows, np.asarray(others, float).reshape(-1, 5)])
    rel = rows[:, :2] - [xr, yr]
    along, lateral, reach = rel @ tangent, rel @ normal, rows[:, 4] + margin
    right, left = lateral[0] - reach[0], lateral[0] + reach[0]
    joined = np.zeros(len(rows), dtype=bool)
    joined[0] = True
    grew = True
    while grew:  # a handful of rows: grow the band until no other row touches it
        grew = False
        for i in np.flatnonzero(~joined):
            beside = abs(along[i] - along[0]) < reach[i] + reach[0]
            touches = lateral[i] - reach[i] <= left and lateral[i] + reach[i] >= right
            if beside and touches:
                right, left = min(right, lateral[i] - reach[i]), max(left, lateral[i] + reach[i])
                joined[i] = grew = True
    return float(right), float(left)


def plan_swerve(x: np.ndarray, obstacle: np.ndarray, path: ReferencePath, veh: VehicleParams, lim: Limits,
                lateral_share: float = 0.8, others: np.ndarray | None = None) -> Swerve:
    """Where to swerve around `obstacle` (row x, y, vx, vy, radius) and the rows of `others` that block
    beside it (`blocked_band_m`), and how hard (module docstring)."""
    lo, hi = lateral_room_m(path, veh, lim)
    right, left = blocked_band_m(x, obstacle, path, veh, lim, others)
    # free space beside the obstacle on each side; prefer the side with more, if it fits the road
    target = left if hi - left >= right - lo else right
    return swerve_to(x, float(np.clip(target, lo, hi)), path, veh, lim, lateral_share)


def yaw_lag_s(veh: VehicleParams, speed_mps: float) -> float:
    """First-order lag [s] of the single-track car's lateral response, m v / (C_f + C_r)."""
    stiffness = veh.cornering_stiffness_front_npr + veh.cornering_stiffness_rear_npr
    return veh.mass_kg * max(speed_mps, 1.0) / stiffness


def swerve_to(x: np.ndarray, target_m: float, path: ReferencePath, veh: VehicleParams, lim: Limits,
              lateral_share: float = 0.8) -> Swerve:
    """The time-optimal friction-limited move of the lateral offset to `target_m` (path frame)."""
    xr, yr, phi = (float(v) for v in path.point(float(x[State.THETA])))
    normal = np.array([-math.sin(phi), math.cos(phi)])
    error = float(normal @ (np.array([x[State.X], x[State.Y]]) - [xr, yr])) - target_m
    lateral_speed = float(normal @ ego_velocity(x))
    a_total = lim.friction_safety * veh.mu * GRAVITY_MPS2
    a_lat = lateral_share * a_total
    # the friction circle's remainder, at most what both axles bear while cornering at a_lat
    a_lon = max(-math.sqrt(max(a_total**2 - a_lat**2, 0.0)), braking_limit_mps2(veh, lim, a_lat))
    sign, t1, t2 = lateral_bang_bang(error, lateral_speed, a_lat, yaw_lag_s(veh, float(x[State.VX])))
    return Swerve(-error, a_lat, a_lon, sign, t1, t1 + t2, lateral_speed)


def lateral_speed_profile(swerve: Swerve, times_s: np.ndarray) -> np.ndarray:
    """e'(t) [m/s] of the swerve (0 after its duration)."""
    t = np.asarray(times_s, float)
    first = np.minimum(t, swerve.switch_s)
    second = np.clip(t - swerve.switch_s, 0.0, swerve.duration_s - swerve.switch_s)
    v = swerve.lateral_speed_mps + swerve.first_sign * swerve.lateral_accel_mps2 * (first - second)
    return np.where(t < swerve.duration_s, v, 0.0)


def evasive_mode(x: np.ndarray, obstacle: np.ndarray, path: ReferencePath, veh: VehicleParams, lim: Limits,
                 steps: int, dt_s: float, lateral_share: float = 0.8,
                 others: np.ndarray | None = None) -> tuple[np.ndarray, Swerve]:
    """(T, nu) analytical friction-limited swerve around `obstacle` and the `others` rows beside it (module
    docstring) and its plan."""
    swerve = plan_swerve(x, obstacle, path, veh, lim, lateral_share, others)
    return swerve_inputs(x, swerve, veh, lim, steps, dt_s), swerve


def swerve_inputs(x: np.ndarray, swerve: Swerve, veh: VehicleParams, lim: Limits, steps: int, dt_s: float,
                  brake: bool = True) -> np.ndarray:
    """(T, nu) steer rates and jerks that fly `swerve` from state x (step 4 of the module docstring); with
    `brake=False` the acceleration is held (a swerve at speed)."""
    u = np.zeros((steps, NU))
    if brake:
        u[:, Input.JERK] = jerk_to(x[State.AX], swerve.longitudinal_accel_mps2, steps, dt_s,
                                   lim.max_jerk_mps3)
    ax = float(x[State.AX]) + np.cumsum(u[:, Input.JERK]) * dt_s
    v = np.maximum(max(float(x[State.VX]), 1.0) + np.cumsum(ax) * dt_s, 1.0)  # (T,) speed after step k
    edges = np.arange(steps + 1) * dt_s
    v_edges = np.r_[max(float(x[State.VX]), 1.0), v]
    psi_rel = np.arcsin(np.clip(lateral_speed_profile(swerve, edges) / v_edges, -0.99, 0.99))
    yaw_rate = np.diff(psi_rel) / dt_s  # r over each step
    # first-order inversion of the yaw lag tau = m v / (C_f + C_r): command r + tau r', r' from the previous
    # step's rate (the car's current one before the first)
    tau = veh.mass_kg * np.maximum(v, 1.0) / (veh.cornering_stiffness_front_npr
                                              + veh.cornering_stiffness_rear_npr)  # yaw_lag_s, vectorised
    kick = tau * np.diff(np.r_[float(x[State.R]), yaw_rate]) / dt_s
    L = veh.wheelbase_m
    k_us = veh.mass_kg * (veh.lr_m / veh.cornering_stiffness_front_npr
                          - veh.lf_m / veh.cornering_stiffness_rear_npr) / L
    target = np.clip((L + k_us * v * v) * (yaw_rate + kick) / v, -lim.max_steer_rad, lim.max_steer_rad)
    target = target.tolist()
    delta, rate_max, rates = float(x[State.DELTA]), lim.max_steer_rate_radps, []
    for k in range(steps):  # plain floats (runs every control step)
        rate = min(max((target[k] - delta) / dt_s, -rate_max), rate_max)
        rates.append(rate)
        delta += rate * dt_s
    u[:, Input.DELTA_RATE] = rates
    return u
