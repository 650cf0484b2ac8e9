"""Safety metrics of a closed-loop run, evaluated on the plant state (also usable on crafted traces).

* `clearance_m`: smallest gap [m] between the ego collision circles (the controller's own body model,
  derived from the body size: `VehicleParams.ego_circle_offsets_m`, `ego_radius_m`) and the obstacles'
  *true* shapes; < 0 is a collision.
* `off_road`: a corner of the true ego body (`VehicleParams.body_corners_m`) beyond a road edge.
* `StopDetector`: stopped once the speed stays below `STOP_SPEED_MPS` for `STOP_HOLD_S`.
* `first_obstacle_s`: where along the path the first obstacle ahead stands (stops and speeds "at the
  first obstacle" refer to it).
* `corridor_obstacles`, `drives_away`, `comes_towards`: the obstacles in the way ahead with their
  velocities; whether one leaves the way, or comes towards a stopped car (its stop is then no safe state).
* `StandingCheck`: whether a car standing where it stopped stays clear of every road user's true motion
  until the scenario ends (a stop is no safe state if one comes from behind or across and hits it).
* `path_blocked`: whether an obstacle stands in the ego's lane ahead, i.e. whether a stop is a stop *before
  an obstacle* (a success) or a stop with the way clear (the run goes on; docs/closed_loop.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.params import VehicleParams
from model.path import ReferencePath
from scenarios.world import Obstacle, body_corners_world, point_polygon_distance

STOP_SPEED_MPS, STOP_HOLD_S = 0.1, 0.5
#: time step [s] of `StandingCheck`'s look ahead: a road user at 50 m/s moves 1 m a step, less than the
#: ego circles' diameter plus the smallest obstacle, so no contact falls between two samples
STANDING_STEP_S = 0.02
#: a pose within this [m] (and 1e-3 rad) of the checked one reuses `StandingCheck`'s result
STANDING_POSE_TOL_M = 0.01
#: lateral room [m] on each side of the ego body that `path_blocked` still counts as blocked: a gap
#: narrower than this beside an obstacle is no way through
BLOCK_MARGIN_M = 0.5
#: an obstacle moving away along the path faster than this [m/s] does not block the way (`path_blocked`)
AWAY_SPEED_MPS = 1.0
#: ... and its velocity within atan(AWAY_MAX_SLOPE) = 15 deg of the path direction: leaving along the lane
AWAY_MAX_SLOPE = math.tan(math.radians(15.0))


def ego_circles(x: float, y: float, psi: float, veh: VehicleParams) -> tuple[np.ndarray, float]:
    """Centres (n, 2) and radius [m] of the ego collision circles at pose (x, y, psi)."""
    c, s = math.cos(psi), math.sin(psi)
    offs = np.array(veh.ego_circle_offsets_m)
    return np.stack([x + offs * c, y + offs * s], axis=1), veh.ego_radius_m


def obstacle_gaps_m(x: float, y: float, psi: float, t_s: float,
                    obstacles: tuple[Obstacle, ...] | list[Obstacle],
                    veh: VehicleParams) -> list[tuple[str, float]]:
    """(name, ego-circle to true-shape gap [m]) of each present obstacle at time t; < 0: collision (a list,
    not a mapping: obstacles built in code may share a name, and none may drop out of the clearance)."""
    centres, radius = ego_circles(x, y, psi, veh)
    return [(ob.name, float(point_polygon_distance(centres, ob.polygon(t_s)).min()) - radius)
            for ob in obstacles if ob.present(t_s)]


def clearance_m(x: float, y: float, psi: float, t_s: float, obstacles: tuple[Obstacle, ...] | list[Obstacle],
                veh: VehicleParams) -> float:
    """Smallest ego-circle to true-shape gap [m] at time t (inf without obstacles); < 0: collision."""
    return min((gap for _, gap in obstacle_gaps_m(x, y, psi, t_s, obstacles, veh)), default=math.inf)


def nearest_obstacle(x: float, y: float, psi: float, t_s: float,
                     obstacles: tuple[Obstacle, ...] | list[Obstacle], veh: VehicleParams) -> str:
    """The name of the present obstacle nearest the ego body at time t ("" without one): the one hit at
    a collision."""
    gaps = obstacle_gaps_m(x, y, psi, t_s, obstacles, veh)
    return min(gaps, key=lambda pair: pair[1], default=("", 0.0))[0]


def off_road(x: float, y: float, psi: float, path: ReferencePath, s_guess_m: float,
             veh: VehicleParams | None = None) -> bool:
    """Whether a corner of the ego body is beyond a road edge (lateral offsets from the path)."""
    veh = veh or VehicleParams()
    corners = body_corners_world(x, y, psi, veh)
    s_here = path.project(x, y, s_guess_m)
    # each corner against the path normal through its own nearest path point: on a curve the CoG's normal
    # would misplace a corner by up to half the body length times the heading error of that normal
    # the window: a corner lies at most ~half a body ahead, more on the inside of a tight curve (by R/(R-d))
    reach_m = veh.body_length_m + abs(veh.body_centre_ahead_of_cog_m) + veh.body_width_m + 5.0
    offsets = [path.lateral_offset(cx, cy, path.nearest_s(cx, cy, s_here - reach_m, s_here + reach_m))
               for cx, cy in corners]
    return max(offsets) > path.left_edge_m or min(offsets) < path.right_edge_m


@dataclass
class StopDetector:
    """Feed (t, speed) samples; `stopped` while the speed has stayed below the threshold for the hold time.

    It is a state, not a latch: a car that drives off again is no longer stopped (a latch would end a run
    as "stopped", a success, at the first obstacle in the way after any earlier standstill, while driving).
    """

    since_s: float | None = None
    stopped: bool = False

    def update(self, t_s: float, speed_mps: float) -> bool:
        if speed_mps < STOP_SPEED_MPS:
            self.since_s = t_s if self.since_s is None else self.since_s
            # the tolerance: plant time is a float sum of 1 ms steps, so 0.5 s of 20 Hz samples must not
            # read as 0.4999... and wait a period longer in about half of the runs
            self.stopped = t_s - self.since_s >= STOP_HOLD_S - 1e-6
        else:
            self.since_s, self.stopped = None, False
        return self.stopped


@dataclass(frozen=True)
class StandingCheck:
    """The smallest gap [m] (`clearance_m`) of the ego standing at a pose to the obstacles' true motion from
    `t_from_s` to `t_to_s`, when it is smallest, and whether the car stays clear (gap >= 0) there."""

    x_m: float
    y_m: float
    psi_rad: float
    gap_m: float
    at_s: float

    @property
    def clear(self) -> bool:
        return self.gap_m >= 0.0

    @classmethod
    def at(cls, x: float, y: float, psi: float, t_from_s: float, t_to_s: float,
           obstacles: tuple[Obstacle, ...] | list[Obstacle], veh: VehicleParams) -> StandingCheck:
        # an obstacle that never moves keeps its present gap (>= 0: the car has not hit it): only movers
        # and the present instant are sampled
        movers = [ob for ob in obstacles if _moves(ob, t_to_s)]
        gap, when = clearance_m(x, y, psi, t_from_s, obstacles, veh), t_from_s
        for t in np.arange(t_from_s + STANDING_STEP_S, t_to_s + 0.5 * STANDING_STEP_S, STANDING_STEP_S):
            g = clearance_m(x, y, psi, float(t), movers, veh)
            if g < gap:
                gap, when = g, float(t)
            if gap < 0.0:
                break
        return cls(x, y, psi, gap, when)

    def holds_for(self, x: float, y: float, psi: float) -> bool:
        """Whether this check applies to a car standing at (x, y, psi): the same pose within tolerance."""
        return (math.hypot(x - self.x_m, y - self.y_m) <= STANDING_POSE_TOL_M
                and abs(psi - self.psi_rad) <= 1e-3)


def _moves(ob: Obstacle, t_to_s: float) -> bool:
    """Whether the obstacle's shape may move before `t_to_s` (a track, or a nonzero velocity from a start
    before it)."""
    return bool(ob.track) or (ob.vx_mps != 0.0 or ob.vy_mps != 0.0) and ob.start_s < t_to_s


def corridor_obstacles(x: float, y: float, psi: float, t_s: float,
                       obstacles: tuple[Obstacle, ...] | list[Obstacle], path: ReferencePath,
                       s_guess_m: float, goal_s_m: float, veh: VehicleParams,
                       margin_m: float = BLOCK_MARGIN_M) -> list[tuple[Obstacle, float, float]]:
    """The obstacles that, where they are at time t, stand in the way straight ahead along the path, each
    with its velocity along and across the path there (along > 0: away from the ego) [m/s].

    The way is the corridor that follows the path at the ego CoG's lateral offset, from the ego body's rear
    (an obstacle beside the car counts) to the goal, as wide as the body plus `margin_m` on each side. Its
    width is the body's, not the lateral spread of a yawed body's corners: a car at rest at an angle would
    otherwise "block" itself on both lanes. An obstacle stands in it when its true shape's extent in path
    coordinates (arc length, lateral offset) overlaps the corridor.
    """
    corners = body_corners_world(x, y, psi, veh)
    s_ego = path.project(x, y, s_guess_m)
    ego_s = [path.project(cx, cy, s_ego) for cx, cy in corners]
    d_ego = path.lateral_offset(x, y, s_ego)
    half_m = 0.5 * veh.body_width_m + margin_m
    lo, hi = d_ego - half_m, d_ego + half_m
    found = []
    for ob in obstacles:
        if not ob.present(t_s):
            continue
        poly = ob.polygon(t_s)
        ob_s = [_arc_length(path, px, py, s_ego, math.hypot(px - x, py - y)) for px, py in poly]
        if max(ob_s) < min(ego_s) or min(ob_s) > goal_s_m:
            continue
        ob_d = [path.lateral_offset(px, py, si) for (px, py), si in zip(poly, ob_s, strict=True)]
        if max(ob_d) >= lo and min(ob_d) <= hi:
            _, _, psi_path = path.point(float(np.mean(ob_s)))
            v = ob.velocity(t_s)
            found.append((ob, float(v[0] * np.cos(psi_path) + v[1] * np.sin(psi_path)),
                          float(-v[0] * np.sin(psi_path) + v[1] * np.cos(psi_path))))
    return found


def drives_away(along_mps: float, across_mps: float) -> bool:
    """Whether an obstacle in the corridor leaves it along the path: faster than `AWAY_SPEED_MPS`, within
    15 deg of the path direction (a lead car driving off; one crossing, square-on or at an angle, does
    not)."""
    return along_mps > AWAY_SPEED_MPS and abs(across_mps) <= AWAY_MAX_SLOPE * along_mps


def comes_towards(along_mps: float) -> bool:
    """Whether an obstacle in the corridor comes towards the ego along the path faster than
    `AWAY_SPEED_MPS` (an oncoming car in the lane): a stopped car is not safe from it."""
    return along_mps < -AWAY_SPEED_MPS


def path_blocked(x: float, y: float, psi: float, t_s: float, obstacles: tuple[Obstacle, ...] | list[Obstacle],
                 path: ReferencePath, s_guess_m: float, goal_s_m: float, veh: VehicleParams,
                 margin_m: float = BLOCK_MARGIN_M) -> bool:
    """Whether an obstacle blocks the way straight ahead along the path: one stands in the corridor
    (`corridor_obstacles`) and does not drive away along it (`drives_away`). The caller passes only the
    obstacles that may justify a stop (`closed_loop`: perceived ones)."""
    found = corridor_obstacles(x, y, psi, t_s, obstacles, path, s_guess_m, goal_s_m, veh, margin_m)
    return any(not drives_away(along, across) for _, along, across in found)


def first_obstacle_s(path: ReferencePath, obstacles: tuple[Obstacle, ...] | list[Obstacle], goal_s_m: float,
                     ego_front_s_m: float) -> float:
    """Arc length [m] of the first obstacle centre (at t = 0) ahead of the ego's front bumper (at
    `ego_front_s_m`), each projected onto the whole path up to the goal; inf if none lies ahead. An
    obstacle behind the ego or beyond the goal is no "first obstacle"; one that enters the scene later
    counts where it enters (`Obstacle.appears_s`)."""
    ahead = []
    s_last, x_last, y_last, _, k_last = (float(v) for v in path.segments[-1])
    for ob in obstacles:
        cx, cy = (float(v) for v in ob.centre(ob.appears_s))  # a road user that enters later: where it does
        # without a goal, search the last (endless) piece only as far as the obstacle can be: one turn of
        # its arc, or its distance along a line (an infinite bound would evaluate an arc at infinity)
        reach_m = 2.0 * math.pi / abs(k_last) if k_last else math.hypot(cx - x_last, cy - y_last) + 10.0
        s_ob = path.nearest_s(cx, cy, 0.0, min(goal_s_m, s_last + reach_m))
        if ego_front_s_m < s_ob < goal_s_m:
            ahead.append(s_ob)
    return min(ahead, default=math.inf)


def _arc_length(path: ReferencePath, x: float, y: float, s_ego_m: float, distance_m: float) -> float:
    """Arc length of the path point closest to (x, y), which lies `distance_m` from the ego (at s_ego_m):
    it is within s_ego +- (distance + 10 m) on any path that does not fold back (exact, `nearest_s`)."""
    reach_m = distance_m + 10.0
    return path.nearest_s(x, y, s_ego_m - reach_m, s_ego_m + reach_m)
