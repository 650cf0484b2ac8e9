"""The four modes of Multi-Modal MPPI: their activation (TCPA, latched per encounter) and their means.

Modes, in sample order: `prior` (the previous solution shifted one step), `brake` (maximum braking),
`accel` (maximum acceleration) and `evasive` (an analytical, friction-limited swerve, `mmppi.evasive`).
The last three are active only during an *encounter* (`ModeActivation`). For each perceived obstacle,
with p_rel, v_rel its position and velocity relative to the ego,

    TCPA = -(p_rel . v_rel) / |v_rel|^2  (time to the closest point of approach; <= 0: receding)
    DCPA = |p_rel + v_rel max(TCPA, 0)|  (distance at that point)

An encounter starts when an approaching obstacle (TCPA > 0) has TCPA below the threshold (2 s, the
paper's rule; `dcpa_gate` optionally also asks for a DCPA small enough for a collision); once the ego has
stopped (speed below 0.1 m/s for 0.5 s) only an obstacle that itself moves (faster than 0.1 m/s) and is on
a collision course with the standing car starts one (a car passing beside it does not). It then
*latches*: braking raises the TCPA (the closing speed falls), so the modes stay active after the TCPA
rises above the threshold until the encounter is over:

* no obstacle approaches any more (each was passed), or
* an obstacle that was on a collision course (approaching with a DCPA below the collision distance, or
  ahead at standstill relative to the ego) still approaches, but none has been on a collision course for
  `MISS_HOLD_S` in a row -- the ego's course now misses it; the hold keeps one step's heading (DCPA swings
  by metres with the heading at 20-30 m) from ending an encounter that braking, having raised the TCPA
  above 2 s, could not start again; other obstacles that merely lie ahead do not hold it -- or
* the ego has stopped.

All sequences are (T, nu) arrays of [steer rate, jerk], within the rate limits, and start from the current
steer angle and acceleration of the state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from model.params import GRAVITY_MPS2, Limits, VehicleParams
from model.vehicle import NU, Input, State

MODES = ("prior", "brake", "accel", "evasive")
#: The ego counts as stopped (an encounter ends) below this speed held this long (as the closed loop's
#: stop detector).
STOP_SPEED_MPS, STOP_HOLD_S = 0.1, 0.5
#: Relative speeds below this are "at rest relative to the ego" [m/s].
REST_SPEED_MPS = 1e-3
#: An encounter whose obstacles still approach ends only after none was on a collision course this long [s].
MISS_HOLD_S = 0.5
#: An obstacle row within this [m] of where a row on course at the last on-course step is now (moved at its
#: velocity) is that obstacle (the rows carry no identity)
HOLD_MATCH_M = 1.0


@dataclass(frozen=True)
class Encounter:
    """The most critical obstacle: its row index, TCPA [s] (clipped at 0) and DCPA [m]; `critical` when the
    extra modes are active this step, `reason` why ("tcpa", "latched") or "" when they are not."""

    index: int
    tcpa_s: float
    dcpa_m: float
    critical: bool
    reason: str = ""


def ego_velocity(x: np.ndarray) -> np.ndarray:
    """World-frame velocity (2,) [m/s] of the state x."""
    c, s = math.cos(x[State.PSI]), math.sin(x[State.PSI])
    return np.array([x[State.VX] * c - x[State.VY] * s, x[State.VX] * s + x[State.VY] * c])


def closest_approach(x: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unclipped TCPA [s] (<= 0 receding; 0 at relative rest) and DCPA [m] of each obstacle row
    `(x, y, vx, vy, radius)` against state x."""
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
    p_rel = obs[:, 0:2] - np.array([x[State.X], x[State.Y]])
    v_rel = obs[:, 2:4] - ego_velocity(x)
    v2 = np.einsum("ij,ij->i", v_rel, v_rel)
    moving = v2 > REST_SPEED_MPS**2
    t = -np.einsum("ij,ij->i", p_rel, v_rel) / np.where(moving, v2, 1.0)
    t = np.where(moving, t, 0.0)
    return t, np.linalg.norm(p_rel + v_rel * np.maximum(t, 0.0)[:, None], axis=1)


def tcpa_dcpa(x: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TCPA [s] (clipped at 0) and DCPA [m] of each obstacle row `(x, y, vx, vy, radius)` against state x."""
    t, d = closest_approach(x, obstacles)
    return np.maximum(t, 0.0), d


def ego_reach_m(veh: VehicleParams) -> float:
    """Radius of a circle around the CoG that holds every ego collision circle [m]."""
    return max(abs(off) for off in veh.ego_circle_offsets_m) + veh.ego_radius_m


def collision_distance_m(obstacles: np.ndarray, veh: VehicleParams, lim: Limits) -> np.ndarray:
    """(n,) centre distance [m] below which an obstacle is a possible collision (reach + radius + D_obs)."""
    return ego_reach_m(veh) + np.asarray(obstacles, float).reshape(-1, 5)[:, 4] + lim.safe_dist_obstacle_m


def on_collision_course(x: np.ndarray, obstacles: np.ndarray, veh: VehicleParams, lim: Limits,
                        approach: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(n,) bool: approaching with a DCPA below the collision distance, or, at rest relative to the ego,
    ahead of it and within the collision distance of its line of travel. `approach`: `closest_approach`'s
    result when the caller has it already."""
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
    t, d = closest_approach(x, obs) if approach is None else approach
    near = collision_distance_m(obs, veh, lim)
    heading = np.array([math.cos(x[State.PSI]), math.sin(x[State.PSI])])
    p_rel = obs[:, 0:2] - np.array([x[State.X], x[State.Y]])
    ahead = p_rel @ heading > 0
    lateral = np.abs(p_rel @ np.array([-heading[1], heading[0]]))
    v_rel = obs[:, 2:4] - ego_velocity(x)
    at_rest = np.einsum("ij,ij->i", v_rel, v_rel) <= REST_SPEED_MPS**2
    return np.where(at_rest, ahead & (lateral < near), (t > 0) & (d < near))


def _critical_order(x: np.ndarray, obs: np.ndarray, veh: VehicleParams, lim: Limits,
                    assessed: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Obstacle rows most critical first: approaching possible collisions, then by TCPA, then by DCPA.
    `assessed`: `_assess`'s result when the caller has it already."""
    t, d, possible = _assess(x, obs, veh, lim) if assessed is None else assessed
    return np.lexsort((d, np.where(t > 0, t, np.inf), ~possible))


def _assess(x: np.ndarray, obs: np.ndarray, veh: VehicleParams,
            lim: Limits) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(TCPA unclipped, DCPA, on a collision course) of every obstacle row, the approach computed once."""
    t, d = closest_approach(x, obs)
    return t, d, on_collision_course(x, obs, veh, lim, (t, d))


def most_critical(x: np.ndarray, obstacles: np.ndarray, veh: VehicleParams, lim: Limits,
                  tcpa_threshold_s: float, dcpa_gate: bool = False,
                  assessed: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                  can_trigger: np.ndarray | None = None) -> Encounter | None:
    """The most critical obstacle (`_critical_order`), `critical` when some approaching obstacle has a TCPA
    below the threshold (with `dcpa_gate`: and a DCPA small enough for a collision; with `can_trigger`, an
    (n,) bool mask: and is one of those); None without obstacles. No latching (`ModeActivation` adds it)."""
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
    if len(obs) == 0:
        return None
    assessed = _assess(x, obs, veh, lim) if assessed is None else assessed
    t, d, _ = assessed
    i = int(_critical_order(x, obs, veh, lim, assessed)[0])
    within = (t > 0) & (t < tcpa_threshold_s)
    if dcpa_gate:
        within &= d < collision_distance_m(obs, veh, lim)
    if can_trigger is not None:
        within &= can_trigger
    triggered = bool(within.any())
    return Encounter(i, float(max(t[i], 0.0)), float(d[i]), triggered, "tcpa" if triggered else "")


@dataclass
class ModeActivation:
    """Whether the extra modes are active, step by step, with the encounter latch of the module docstring.

    `update` is called once per control step (dt_s apart) with the state and the perceived obstacles.
    """

    tcpa_threshold_s: float = 2.0
    dcpa_gate: bool = False
    dt_s: float = 0.05
    latched: bool = False
    slow_steps: int = 0
    miss_steps: int = 0
    #: (n, 4) [x, y, vx, vy] of the rows on a collision course at the last step with one
    on_course_rows: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    def reset(self) -> None:
        self.latched, self.slow_steps, self.miss_steps = False, 0, 0
        self.on_course_rows = np.zeros((0, 4))

    def _held_still_approaching(self, obs: np.ndarray, tcpa: np.ndarray) -> bool:
        """Whether a row that was on course at the last on-course step (moved on at its velocity since)
        still approaches."""
        if not len(self.on_course_rows):
            return False
        then = self.on_course_rows
        now_xy = then[:, 0:2] + then[:, 2:4] * self.miss_steps * self.dt_s
        gaps = np.linalg.norm(obs[:, None, 0:2] - now_xy[None, :, :], axis=2)  # (rows now, rows then)
        return bool(((gaps <= HOLD_MATCH_M).any(axis=1) & (tcpa > 0)).any())

    def update(self, x: np.ndarray, obstacles: np.ndarray, veh: VehicleParams,
               lim: Limits) -> Encounter | None:
        obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
        speed = math.hypot(x[State.VX], x[State.VY])
        self.slow_steps = self.slow_steps + 1 if speed < STOP_SPEED_MPS else 0
        stopped = self.slow_steps * self.dt_s >= STOP_HOLD_S
        if len(obs) == 0:
            self.latched = False
            return None
        assessed = _assess(x, obs, veh, lim)
        # at a standstill only an obstacle that moves itself, on a collision course with the standing car,
        # can start an encounter (a static one only approaches a creeping ego, whose stop ended the last)
        movers = (np.hypot(obs[:, 2], obs[:, 3]) > STOP_SPEED_MPS) & assessed[2] if stopped else None
        enc = most_critical(x, obs, veh, lim, self.tcpa_threshold_s, self.dcpa_gate, assessed, movers)
        on_course = bool(assessed[2].any())
        if on_course:
            self.miss_steps, self.on_course_rows = 0, obs[assessed[2], 0:4].copy()
        else:
            self.miss_steps += 1
        if enc.critical:
            self.latched = True
            return enc
        holding = (self.miss_steps * self.dt_s < MISS_HOLD_S - 1e-9
                   and self._held_still_approaching(obs, assessed[0]))
        if self.latched and not stopped and (on_course or holding):
            return Encounter(enc.index, enc.tcpa_s, enc.dcpa_m, True, "latched")
        self.latched = False
        return Encounter(enc.index, enc.tcpa_s, enc.dcpa_m, False)


def most_critical_rows(x: np.ndarray, obstacles: np.ndarray, slots: int, veh: VehicleParams | None = None,
                       lim: Limits | None = None) -> np.ndarray:
    """Indices (ascending) of the at most `slots` most critical rows of `obstacles` (n, 5)."""
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
    if len(obs) <= slots:
        return np.arange(len(obs))
    return np.sort(_critical_order(x, obs, veh or VehicleParams(), lim or Limits())[:slots])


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


@lru_cache(maxsize=256)  # pure in its (frozen, hashable) arguments; called every control step
def braking_limit_mps2(veh: VehicleParams, lim: Limits, lateral_mps2: float = 0.0) -> float:
    """Strongest deceleration (negative) within the actuator limit and both axles' friction margin, while
    cornering at `lateral_mps2`.

    Axle i carries F_x,i = b_i m |a| (b_i from the brake split and EBD blend, as in `model.tyre`) and, in
    steady cornering, F_y,f = m a_y l_r / L, F_y,r = m a_y l_f / L; it may use s mu F_z,i, where braking
    moves load forward: F_zf = m (g l_r + |a| h) / L, F_zr = m (g l_f - |a| h) / L. Solved by bisection on
    |a| (the axle conditions are monotone in it). Straight ahead with ideal EBD it is s mu g; cornering, the
    unloaded rear axle limits it (a braked swerve at the friction circle's remainder would spin the car).
    """
    lo, hi = 0.0, -lim.min_accel_mps2
    if _braking_within_friction(hi, veh, lim, lateral_mps2):
        return -hi
    if not _braking_within_friction(0.0, veh, lim, lateral_mps2):
        return 0.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _braking_within_friction(mid, veh, lim, lateral_mps2) else (lo, mid)
    return -lo


def _braking_within_friction(decel: float, veh: VehicleParams, lim: Limits,
                             lateral_mps2: float = 0.0) -> bool:
    """Both axles within s mu F_z when braking at `decel` [m/s^2] while cornering at `lateral_mps2` (same
    brake split rule as `model.tyre`; steady-state axle lateral forces)."""
    L, h, m = veh.wheelbase_m, veh.cog_height_m, veh.mass_kg
    fz_f = m * (GRAVITY_MPS2 * veh.lr_m + decel * h) / L
    fz_r = max(m * (GRAVITY_MPS2 * veh.lf_m - decel * h) / L, 1e-9)
    share = (1 - veh.brake_ebd) * veh.brake_split_front + veh.brake_ebd * fz_f / (fz_f + fz_r)
    fy_f, fy_r = m * lateral_mps2 * veh.lr_m / L, m * lateral_mps2 * veh.lf_m / L
    s_mu = lim.friction_safety * veh.mu
    return (math.hypot(share * m * decel, fy_f) <= s_mu * fz_f
            and math.hypot((1 - share) * m * decel, fy_r) <= s_mu * fz_r)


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


#: Extra lateral clearance [m] on each side of the body within which an obstacle blocks the path.
BLOCK_MARGIN_M = 0.5


def blocks_path(x: np.ndarray, obstacles: np.ndarray, path: Any, veh: VehicleParams,
                margin_m: float = BLOCK_MARGIN_M, horizon_s: float = 2.5,
                ahead_m: float = math.inf) -> np.ndarray:
    """(n,) bool: the obstacle lies on the reference path ahead of the ego's rear (and at most `ahead_m`
    beyond the ego's path position), now or at some time of the horizon (constant velocity): its centre
    within half the body width + its radius + `margin_m` of the path's centre line at one of 6 times 0,
    horizon / 5, ..., horizon, or on the other side of the centre line than at the time before (it crossed
    it in between). The ego's path position is searched within theta +- 30 m (theta is the path position
    in the closed loop).

    This decides whether the extra modes' manoeuvres have a *purpose* (`mode_relief`): the path is where
    the nominal cost steers the car, so an obstacle beside it (the other lane of a double lane change) needs
    no stop or swerve even while it is on a collision course with the car's current heading, and one that
    crosses it ahead (a cyclist from the side) does.
    """
    obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
    # plain floats: a handful of rows every control step, where numpy's per-call overhead dominates
    ex, ey, theta = float(x[State.X]), float(x[State.Y]), float(x[State.THETA])
    s_ego = path.nearest_s(ex, ey, theta - 30.0, theta + 30.0)
    rear_s = s_ego - 0.5 * veh.body_length_m
    times = [horizon_s * i / 5 for i in range(6)]
    half_width_m = 0.5 * veh.body_width_m + margin_m
    out = np.zeros(len(obs), dtype=bool)
    for i, (ox, oy, ovx, ovy, radius) in enumerate(obs.tolist()):
        moving = ovx * ovx + ovy * ovy > REST_SPEED_MPS**2
        side = 0.0  # sign of the lateral offset at the previous time ahead of the rear (0: none yet)
        for t in times if moving else times[:1]:
            px, py = ox + ovx * t, oy + ovy * t
            reach_m = math.hypot(px - ex, py - ey) + 10.0  # on a path that does not fold back
            s = path.nearest_s(px, py, s_ego - reach_m, s_ego + reach_m)
            if s < rear_s or s > s_ego + ahead_m:
                side = 0.0
                continue
            d = path.lateral_offset(px, py, s)
            if abs(d) < half_width_m + radius or side * d < 0:
                out[i] = True
                break
            side = math.copysign(1.0, d)
    return out
