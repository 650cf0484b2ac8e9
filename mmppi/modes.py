"""The four modes of Multi-Modal MPPI: their activation (TCPA) and their mean input sequences.

Modes, in sample order: `prior` (the previous solution shifted one step), `brake` (maximum braking),
`accel` (maximum acceleration) and `evasive` (an analytical, friction-limited swerve). The last three are
active only while some perceived obstacle is *critical*: its time to the closest point of approach

    TCPA = -(p_rel . v_rel) / |v_rel|^2, clipped at 0     (p_rel, v_rel: obstacle relative to the ego)

is below the threshold (2 s) and its distance at that point, DCPA = |p_rel + v_rel TCPA|, is small enough
for the ego body (bounding radius) plus the obstacle and the obstacle safety distance to overlap.

All sequences are (T, nu) arrays of [steer rate, jerk], within the rate limits, and start from the current
steer angle and acceleration of the state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.params import GRAVITY_MPS2, Limits, VehicleParams
from model.path import ReferencePath
from model.vehicle import NU, Input, State

MODES = ("prior", "brake", "accel", "evasive")


@dataclass(frozen=True)
class Encounter:
    """The most critical obstacle: its row index, TCPA [s] and DCPA [m]; `critical` if modes activate."""

    index: int
    tcpa_s: float
    dcpa_m: float
    critical: bool


def ego_velocity(x: np.ndarray) -> np.ndarray:
    """World-frame velocity (2,) [m/s] of the state x."""
    c, s = math.cos(x[State.PSI]), math.sin(x[State.PSI])
    return np.array([x[State.VX] * c - x[State.VY] * s, x[State.VX] * s + x[State.VY] * c])


def tcpa_dcpa(x: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TCPA [s] (clipped at 0) and DCPA [m] of each obstacle row `(x, y, vx, vy, radius)` against state x."""
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
    p_rel = obs[:, 0:2] - np.array([x[State.X], x[State.Y]])
    v_rel = obs[:, 2:4] - ego_velocity(x)
    v2 = np.einsum("ij,ij->i", v_rel, v_rel)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(v2 > 1e-9, -np.einsum("ij,ij->i", p_rel, v_rel) / v2, 0.0)
    t = np.maximum(t, 0.0)
    return t, np.linalg.norm(p_rel + v_rel * t[:, None], axis=1)


def ego_reach_m(veh: VehicleParams) -> float:
    """Radius of a circle around the CoG that holds both ego collision circles [m]."""
    return max(abs(veh.ego_offset_front_m), abs(veh.ego_offset_rear_m)) + veh.ego_radius_m


def most_critical(x: np.ndarray, obstacles: np.ndarray, veh: VehicleParams, lim: Limits,
                  tcpa_threshold_s: float) -> Encounter | None:
    """The obstacle that activates the modes first (smallest TCPA among possible collisions), or None."""
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
    if len(obs) == 0:
        return None
    t, d = tcpa_dcpa(x, obs)
    possible = d < ego_reach_m(veh) + obs[:, 4] + lim.safe_dist_obstacle_m
    order = np.lexsort((d, t, ~possible))  # possible collisions first, then by TCPA, then by DCPA
    i = int(order[0])
    return Encounter(i, float(t[i]), float(d[i]), bool(possible[i] and t[i] < tcpa_threshold_s))


def keep_most_critical(x: np.ndarray, obstacles: np.ndarray, slots: int) -> tuple[np.ndarray, int]:
    """At most `slots` obstacle rows, most critical first (possible collision, TCPA, distance); dropped."""
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
    if len(obs) <= slots:
        return obs, 0
    t, d = tcpa_dcpa(x, obs)
    dist = np.linalg.norm(obs[:, :2] - np.array([x[State.X], x[State.Y]]), axis=1)
    order = np.lexsort((dist, t, d - obs[:, 4]))
    return obs[np.sort(order[:slots])], len(obs) - slots


def shifted(u_prev: np.ndarray) -> np.ndarray:
    """The previous solution shifted one step, the last input repeated (the `prior` mode's mean)."""
    return np.concatenate([u_prev[1:], u_prev[-1:]], axis=0)


def jerk_to(ax0_mps2: float, target_mps2: float, steps: int, dt_s: float, max_jerk: float) -> np.ndarray:
    """(T,) jerk taking ax from ax0 to target as fast as |jerk| <= max_jerk allows, then holding it."""
    # closed form of "full jerk until the last step, which lands exactly on the target, then hold"
    jerk = np.zeros(steps)
    gap, per_step = float(target_mps2) - float(ax0_mps2), max_jerk * dt_s
    if gap == 0.0 or per_step <= 0.0:
        return jerk
    full = min(int(abs(gap) // per_step), steps)
    jerk[:full] = math.copysign(max_jerk, gap)
    if full < steps:
        jerk[full] = (gap - math.copysign(full * per_step, gap)) / dt_s
    return jerk


def _axle_limit(share: float, load_arm_m: float, transfer_sign: float, veh: VehicleParams,
                lim: Limits) -> float:
    """Largest |a| with share * m |a| <= s mu F_z, F_z = m (g arm + transfer_sign |a| h) / L (inf if none)."""
    if share <= 0:
        return math.inf
    s_mu = lim.friction_safety * veh.mu
    denom = share * veh.wheelbase_m - transfer_sign * s_mu * veh.cog_height_m
    return s_mu * GRAVITY_MPS2 * load_arm_m / denom if denom > 0 else math.inf


def braking_limit_mps2(veh: VehicleParams, lim: Limits) -> float:
    """Strongest deceleration (negative) within the actuator limit and both axles' friction margin.

    Axle i carries F_x,i = b_i m |a| (b_i from the brake split and EBD blend, as in `model.tyre`) and may
    use s mu F_z,i, where braking moves load forward: F_zf = m (g l_r + |a| h) / L,
    F_zr = m (g l_f - |a| h) / L. Solved by bisection on |a|; with ideal EBD it is s mu g.
    """
    best, lo, hi = 0.0, 0.0, -lim.min_accel_mps2
    if _braking_within_friction(hi, veh, lim):
        return -hi
    for _ in range(40):  # bisection on the deceleration magnitude (the axle conditions are monotone)
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _braking_within_friction(mid, veh, lim) else (lo, mid)
        best = lo
    return -best


def _braking_within_friction(decel: float, veh: VehicleParams, lim: Limits) -> bool:
    """Both axles within s mu F_z when braking at `decel` [m/s^2] (same split rule as `model.tyre`)."""
    L, h, m = veh.wheelbase_m, veh.cog_height_m, veh.mass_kg
    fz_f = m * (GRAVITY_MPS2 * veh.lr_m + decel * h) / L
    fz_r = max(m * (GRAVITY_MPS2 * veh.lf_m - decel * h) / L, 1e-9)
    share = (1 - veh.brake_ebd) * veh.brake_split_front + veh.brake_ebd * fz_f / (fz_f + fz_r)
    s_mu = lim.friction_safety * veh.mu
    return share * m * decel <= s_mu * fz_f and (1 - share) * m * decel <= s_mu * fz_r


def acceleration_limit_mps2(veh: VehicleParams, lim: Limits) -> float:
    """Strongest acceleration within the drive limit and the driven axles' friction (load moves rearward)."""
    front = _axle_limit(veh.drive_split_front, veh.lr_m, -1.0, veh, lim)
    rear = _axle_limit(1.0 - veh.drive_split_front, veh.lf_m, +1.0, veh, lim)
    return min(lim.max_accel_mps2, front, rear)


def longitudinal_mode(x: np.ndarray, target_mps2: float, steps: int, dt_s: float, lim: Limits) -> np.ndarray:
    """(T, nu): hold the steering (zero rate), jerk to `target_mps2` and hold (brake / accel modes)."""
    u = np.zeros((steps, NU))
    u[:, Input.JERK] = jerk_to(x[State.AX], target_mps2, steps, dt_s, lim.max_jerk_mps3)
    return u


@dataclass(frozen=True)
class Swerve:
    """The evasive manoeuvre chosen for an encounter (for logging and plots)."""

    lateral_shift_m: float  # signed, left positive, relative to the ego's current lateral offset
    lateral_accel_mps2: float
    longitudinal_accel_mps2: float
    duration_s: float


def plan_swerve(x: np.ndarray, obstacle: np.ndarray, path: ReferencePath, veh: VehicleParams, lim: Limits,
                lateral_share: float = 0.8) -> Swerve:
    """Where to swerve and how hard (see `evasive_mode`)."""
    theta = x[State.THETA]
    xr, yr, phi = (float(v) for v in path.point(float(theta)))
    normal = np.array([-math.sin(phi), math.cos(phi)])
    d_ego = float(normal @ (np.array([x[State.X], x[State.Y]]) - [xr, yr]))
    d_obs = float(normal @ (obstacle[:2] - [xr, yr]))
    clearance = obstacle[4] + veh.ego_radius_m + 0.5 * lim.safe_dist_obstacle_m
    lo = path.right_edge_m + veh.ego_radius_m + lim.safe_dist_edge_m
    hi = path.left_edge_m - veh.ego_radius_m - lim.safe_dist_edge_m
    left, right = d_obs + clearance, d_obs - clearance
    # free space beside the obstacle on each side; prefer the side with more, if it fits the road
    space_left, space_right = hi - left, right - lo
    target = left if space_left >= space_right else right
    target = float(np.clip(target, lo, hi))
    a_total = lim.friction_safety * veh.mu * GRAVITY_MPS2
    a_lat = lateral_share * a_total
    a_lon = max(-math.sqrt(max(a_total**2 - a_lat**2, 0.0)), braking_limit_mps2(veh, lim))
    shift = target - d_ego
    duration = math.sqrt(2 * math.pi * abs(shift) / a_lat) if a_lat > 0 else math.inf
    return Swerve(shift, a_lat, a_lon, duration)


def evasive_mode(x: np.ndarray, obstacle: np.ndarray, path: ReferencePath, veh: VehicleParams, lim: Limits,
                 steps: int, dt_s: float, lateral_share: float = 0.8) -> tuple[np.ndarray, Swerve]:
    """(T, nu) analytical friction-limited swerve around `obstacle` (row x, y, vx, vy, radius).

    Derivation, after the "wary" evasive manoeuvre of Fors, Olofsson and Nielsen (IEEE T-IV 2020), which
    splits the friction budget between the lateral and the longitudinal direction:

    1. Friction budget a = s mu g (s = friction safety). The lateral part is a_y = c a (c = lateral_share,
       0.8); the rest of the friction circle, a_x = -sqrt(a^2 - a_y^2) (= -0.6 a), brakes.
    2. Side: the lateral offsets (path frame) that clear the obstacle by r_obs + r_ego + D_obs / 2 on its
       left and on its right, clipped to the road (edges minus r_ego and D_edge); the side with more free
       road is taken. The shift Delta y is that target minus the ego's current offset.
    3. Lateral profile: one period of a_y(t) = a_y sin(2 pi t / tau) moves the car sideways by
       a_y tau^2 / (2 pi) and ends with zero lateral speed, so tau = sqrt(2 pi |Delta y| / a_y); after tau
       the car drives straight in the new lateral position.
    4. Steering: the single-track steady-state relation r = v d / (L + K_us v^2) with a_y = v r gives
       d(t) = (L + K_us v(t)^2) a_y(t) / v(t)^2, K_us = m (l_r / C_f - l_f / C_r) / L, v(t) from the
       braking profile. The steer rate tracks d(t) within the steer-rate limit; the jerk reaches a_x as
       fast as the jerk limit allows.
    The analytical sequence is only the mean of this mode's samples: MPPI perturbs and re-weights it.
    """
    swerve = plan_swerve(x, obstacle, path, veh, lim, lateral_share)
    u = np.zeros((steps, NU))
    u[:, Input.JERK] = jerk_to(x[State.AX], swerve.longitudinal_accel_mps2, steps, dt_s, lim.max_jerk_mps3)
    L = veh.wheelbase_m
    k_us = veh.mass_kg * (veh.lr_m / veh.cornering_stiffness_front_npr
                          - veh.lf_m / veh.cornering_stiffness_rear_npr) / L
    v, ax, delta = max(float(x[State.VX]), 1.0), float(x[State.AX]), float(x[State.DELTA])
    sign = math.copysign(1.0, swerve.lateral_shift_m)
    jerk = u[:, Input.JERK].tolist()
    d_max, rate_max = lim.max_steer_rad, lim.max_steer_rate_radps
    rates = []
    for k in range(steps):  # plain floats (runs every control step)
        t_next = (k + 1) * dt_s
        ay = (sign * swerve.lateral_accel_mps2 * math.sin(2 * math.pi * t_next / swerve.duration_s)
              if t_next < swerve.duration_s else 0.0)
        ax += jerk[k] * dt_s
        v = max(v + ax * dt_s, 1.0)
        target = min(max((L + k_us * v * v) * ay / (v * v), -d_max), d_max)
        rate = min(max((target - delta) / dt_s, -rate_max), rate_max)
        rates.append(rate)
        delta += rate * dt_s
    u[:, Input.DELTA_RATE] = rates
    return u, swerve
