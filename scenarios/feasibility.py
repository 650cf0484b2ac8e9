"""Open-loop plant probes of a scenario's stated premises ("a full stop is feasible", "every lateral escape
collides").

A probe drives the plant straight at the scenario speed (a proportional speed hold) until the obstacles
are revealed (checked at the 20 Hz control instants, as in the closed loop), then -- from that control
instant on, as a controller in lockstep would -- applies one action until the end:

* `brake`: the strongest braking any controller here can command -- jerk-limited (`Limits.max_jerk_mps3`)
  ramp to `Limits.min_accel_mps2` (-9 m/s^2), steering straight;
* `hold`: keep the speed, steering straight;
* `accel`: jerk-limited ramp to `Limits.max_accel_mps2`, steering straight;
* `swerve`: a double lane change at speed: around each revealed obstacle in turn to the side with more
  free road (clearing it by r_obs + r_ego + D_obs, as the evasive mode aims), each lane change as short as
  the whole friction budget allows, the speed held;
* `escape`: a move to a given lateral offset (`Escape.target_m`) with a given share of the friction budget
  lateral, braking with what the axles bear beside it (`Escape.brake`) or holding the speed.
  `lateral_escapes` lists a family of them over every offset the road allows.

A lane change follows a cosine offset profile, e(s) = e0 + (e1 - e0) (1 - cos(pi (s - s0) / L)) / 2, whose
peak lateral acceleration v^2 (e1 - e0) pi^2 / (2 L^2) is the allowed one; the plant steers along it with
pure pursuit (lookahead max(4 m, 0.9 s x speed): shorter ones spun the plant at 100 km/h), a tracker
that needs no model of the car.

The outcome says whether an ego collision circle touched an obstacle's true shape, the smallest
clearance, whether the body left the road, the peak sideslip, and where and when the car stopped.
`tests/test_scenarios.py` checks each scenario's premises with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.params import Limits
from scenarios.catalog import Scenario
from scenarios.closed_loop import CONTROL_DT_S
from scenarios.metrics import clearance_m, off_road
from scenarios.prediction_params import prediction_vehicle

ACTIONS = ("brake", "hold", "accel", "swerve", "escape")
LOOKAHEAD_MIN_M, LOOKAHEAD_S = 4.0, 0.9  # pure pursuit lookahead max(4 m, 0.9 s x speed)


@dataclass(frozen=True)
class ProbeOutcome:
    action: str
    collision: bool
    min_clearance_m: float
    stopped: bool
    reveal_s: float | None
    end_x_m: float
    loss_of_control: bool = False
    off_road: bool = False
    max_abs_sideslip_deg: float = 0.0
    stop_s: float | None = None  # when the speed first fell below 0.1 m/s

    @property
    def escaped(self) -> bool:
        """No collision, the body stayed on the road and the car stayed under control."""
        return not (self.collision or self.off_road or self.loss_of_control)


@dataclass(frozen=True)
class Escape:
    """A lateral escape: move the CoG to `target_m` (path frame) with `lateral_share` of the friction."""

    target_m: float
    lateral_share: float
    brake: bool


def lateral_escapes(scenario: Scenario, n_targets: int = 9) -> list[Escape]:
    """Escapes to `n_targets` offsets spread over the whole road (the body inside the edges), each at the
    full friction budget lateral with the speed held and at the wary split (0.8 lateral) with braking."""
    lo, hi = _road_room(scenario)
    targets = np.linspace(lo, hi, n_targets)
    return [Escape(float(t), share, brake) for t in targets for share, brake in ((0.999, False), (0.8, True))]


def _road_room(scenario: Scenario) -> tuple[float, float]:
    """CoG offsets that keep the body on the road (no safety margin: any escape the road allows)."""
    half = 0.5 * prediction_vehicle(scenario.mu).body_width_m
    return scenario.path.right_edge_m + half, scenario.path.left_edge_m - half


def probe(scenario: Scenario, action: str, duration_s: float | None = None,
          escape: Escape | None = None) -> ProbeOutcome:
    """Run the plant open loop with `action` from the reveal on (module docstring)."""
    from scenarios.plant import DoubleTrackPlant

    if action not in ACTIONS:
        raise ValueError(f"action must be one of {ACTIONS}, got {action!r}")
    if (action == "escape") != (escape is not None):
        raise ValueError("an Escape is given with action 'escape', and only then")
    lim, veh = Limits(), prediction_vehicle(scenario.mu)
    plant = DoubleTrackPlant(mu=scenario.mu)
    path = scenario.path
    x0, y0, psi0 = (float(v) for v in path.point(0.0))
    plant.reset(x_m=x0 - math.sin(psi0) * scenario.ego_y_m, y_m=y0 + math.cos(psi0) * scenario.ego_y_m,
                psi_rad=psi0, speed_mps=scenario.speed_mps)
    perception = scenario.perception(veh)
    dt = 1e-3  # the plant step
    every = round(CONTROL_DT_S / dt)
    react_at, cmd, steer, profile, decel = None, 0.0, 0.0, None, lim.min_accel_mps2
    clearance, collision, left_road, beta_max, theta, stop_s = math.inf, False, False, 0.0, 0.0, None
    for i in range(int((duration_s or scenario.duration_s) / dt)):
        st = plant.state
        if i % every == 0:
            theta = path.project(st.x_m, st.y_m, theta)
            if react_at is None:
                seen = perception.perceive(st.t_s, np.array([st.x_m, st.y_m]), st.psi_rad, st.speed_mps)
                if len(seen):
                    react_at = st.t_s
                    profile, decel = _lateral_plan(scenario, action, escape, st, theta, seen, veh, lim)
            if profile is not None:
                steer = _pure_pursuit(path, profile, st, theta, veh, lim)
        hold = float(np.clip(0.5 * (scenario.speed_mps - st.vx_mps), -2.0, 2.0))
        if react_at is None or action in ("hold", "swerve") or (action == "escape" and not escape.brake):
            cmd = hold
        else:
            target = lim.max_accel_mps2 if action == "accel" else decel
            cmd += float(np.clip(target - cmd, -lim.max_jerk_mps3 * dt, lim.max_jerk_mps3 * dt))
        plant.step(steer, cmd)
        if i % 5 == 4:
            st = plant.state
            gap = clearance_m(st.x_m, st.y_m, st.psi_rad, st.t_s, scenario.obstacles, veh)
            clearance = min(clearance, gap)
            collision |= gap < 0
            left_road |= off_road(st.x_m, st.y_m, st.psi_rad, path, theta, veh)
            if st.speed_mps > 2.0:
                beta_max = max(beta_max, abs(math.degrees(st.sideslip_rad)))
            if stop_s is None and st.speed_mps < 0.1:
                stop_s = st.t_s
    st = plant.state
    return ProbeOutcome(action, collision, clearance, st.speed_mps < 0.1, react_at, st.x_m,
                        plant.loss_of_control is not None, left_road, beta_max, stop_s)


@dataclass(frozen=True)
class OffsetProfile:
    """Piecewise lateral offset along the path: cosine transitions (s_start, length, e_from, e_to)."""

    start_m: float
    offset_m: float
    transitions: tuple[tuple[float, float, float, float], ...]

    def __call__(self, s_m: float) -> float:
        e = self.offset_m
        for s0, length, e0, e1 in self.transitions:
            if s_m >= s0 + length:
                e = e1
            elif s_m > s0:
                return e0 + (e1 - e0) * 0.5 * (1.0 - math.cos(math.pi * (s_m - s0) / length))
        return e


def _change_length_m(shift_m: float, speed_mps: float, accel_mps2: float) -> float:
    """Length of a cosine lane change of `shift_m` whose peak lateral acceleration is `accel_mps2`."""
    return max(math.pi * speed_mps * math.sqrt(abs(shift_m) / (2.0 * accel_mps2)), 1.0)


def _lateral_plan(scenario: Scenario, action: str, escape: Escape | None, st, theta: float, seen: np.ndarray,
                  veh, lim: Limits) -> tuple[OffsetProfile | None, float]:
    """(the offset profile to track, the braking to ramp to) of an action, planned at the reveal."""
    from mmppi.modes import braking_limit_mps2

    if action not in ("swerve", "escape"):
        return None, lim.min_accel_mps2
    path, speed = scenario.path, max(st.speed_mps, 1.0)
    e_now = path.lateral_offset(st.x_m, st.y_m, theta)
    a_total = lim.friction_safety * veh.mu * 9.81
    if action == "escape":
        a_lat = escape.lateral_share * a_total
        length = _change_length_m(escape.target_m - e_now, speed, a_lat)
        decel = braking_limit_mps2(veh, lim, a_lat)
        return OffsetProfile(theta, e_now, ((theta, length, e_now, escape.target_m),)), decel
    transitions, e_from, s_free = [], e_now, theta
    lo, hi = _road_room(scenario)
    for row in sorted(seen, key=lambda r: path.project(r[0], r[1], theta)):
        s_obs = path.project(row[0], row[1], theta)
        d_obs = path.lateral_offset(row[0], row[1], s_obs)
        clearance = row[4] + veh.ego_radius_m + lim.safe_dist_obstacle_m
        left, right = d_obs + clearance, d_obs - clearance
        if right < e_from < left:  # this obstacle is in the way: change to its freer side
            target = float(np.clip(left if hi - left >= right - lo else right, lo, hi))
            length = _change_length_m(target - e_from, speed, a_total)
            reach = max(abs(o) for o in veh.ego_circle_offsets_m) + clearance
            start = max(s_free, s_obs - reach - length)
            transitions.append((start, length, e_from, target))
            e_from, s_free = target, s_obs + reach
    return OffsetProfile(theta, e_now, tuple(transitions)), lim.min_accel_mps2


def _pure_pursuit(path, profile: OffsetProfile, st, theta: float, veh, lim: Limits) -> float:
    """Steer angle [rad] towards the profile point one lookahead ahead (pure pursuit)."""
    lookahead = max(LOOKAHEAD_MIN_M, LOOKAHEAD_S * st.speed_mps)
    s_target = theta + lookahead
    xr, yr, phi = (float(v) for v in path.point(s_target))
    e = profile(s_target)
    tx, ty = xr - math.sin(phi) * e, yr + math.cos(phi) * e
    alpha = math.atan2(ty - st.y_m, tx - st.x_m) - st.psi_rad
    dist = max(math.hypot(tx - st.x_m, ty - st.y_m), 1.0)
    steer = math.atan2(2.0 * veh.wheelbase_m * math.sin(alpha), dist)
    return float(np.clip(steer, -lim.max_steer_rad, lim.max_steer_rad))
