"""The world of a scenario: road, obstacles with true shapes, occluders, and what the ego perceives.

* Obstacles move at constant velocity (optionally starting at `start_s`) and have a true rectangular shape
  (`length_m` x `width_m`, aligned with `heading_rad`), used for collision checks; the controller sees a
  circle of `radius_m` (default: the rectangle's circumscribed circle) at the obstacle's centre.
* Perception latches: an obstacle is perceived from the first moment its reveal condition holds —
  `ttc`: time to collision TTC = longitudinal gap (ego front bumper to the obstacle's near face, along the
  ego heading) / closing speed <= `reveal_ttc_s`; `distance`: centre distance <= `reveal_distance_m`;
  `visible`: the line of sight from the ego sensor (front bumper centre) to any corner of the obstacle is
  not blocked by an occluder polygon. With `together`, every obstacle is revealed with the first one.
  Perceived velocities are the true ones (constant-velocity
  prediction is the controller's job).
* A recorded obstacle with `track_lifetime` (a CommonRoad road user that enters or leaves the scene) exists
  only while its track runs: before and after, it is neither perceived nor collided with.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields

import numpy as np

from model.params import VehicleParams

REVEAL_KINDS = ("ttc", "distance", "visible", "always")


@dataclass(frozen=True)
class Obstacle:
    name: str
    x_m: float
    y_m: float
    length_m: float = 1.4
    width_m: float = 1.4
    heading_rad: float = 0.0
    vx_mps: float = 0.0
    vy_mps: float = 0.0
    start_s: float = 0.0  # moves from this time on (stands still before)
    radius_m: float = 0.0  # each controller circle's radius as given; 0: `circle_radius_m` circumscribes
    # controller circles along the box's length, each covering 1/circles of it: a long car beside the lane
    # is no longer one wide circle that reaches into the ego's lane (each takes one obstacle slot)
    circles: int = 1
    # optional recorded trajectory, rows (t_s, x_m, y_m, heading_rad) with rising t: the obstacle follows it
    # (linear interpolation, held before the first and after the last row) instead of its constant velocity
    track: tuple[tuple[float, float, float, float], ...] = ()
    # a recorded road user that enters or leaves the scene: present only from the track's first row to its
    # last (perceived, collidable and drawn only then); False: present at all times
    track_lifetime: bool = False

    def __post_init__(self) -> None:
        """Checks every field (numbers finite, sizes > 0, radius >= 0) and fills in the default radius."""
        if not isinstance(self.name, str):
            raise ValueError(f"Obstacle name = {self.name!r}: must be a string")
        if self.track:
            track = np.asarray(self.track, dtype=float)
            if track.ndim != 2 or track.shape[1] != 4 or len(track) < 2 or not np.all(np.isfinite(track)):
                raise ValueError(f"Obstacle {self.name!r}: track must be >= 2 finite rows (t_s, x_m, y_m, "
                                 "heading_rad)")
            if not np.all(np.diff(track[:, 0]) > 0):
                raise ValueError(f"Obstacle {self.name!r}: track times must rise strictly")
            track[:, 3] = np.unwrap(track[:, 3])
            object.__setattr__(self, "track", tuple(map(tuple, track.tolist())))
        if isinstance(self.circles, bool) or not isinstance(self.circles, numbers.Integral) \
                or self.circles < 1:
            raise ValueError(f"Obstacle {self.name!r}: circles = {self.circles!r} must be an integer >= 1")
        object.__setattr__(self, "circles", int(self.circles))
        if not isinstance(self.track_lifetime, bool):
            raise ValueError(f"Obstacle {self.name!r}: track_lifetime = {self.track_lifetime!r} must be true "
                             "or false")
        if self.track_lifetime and not self.track:
            raise ValueError(f"Obstacle {self.name!r}: track_lifetime needs a track")
        for f in fields(self):
            if f.name in ("name", "track", "track_lifetime", "circles"):
                continue
            value = getattr(self, f.name)
            # bool is an int subclass, but `x_m = true` is a mistake, not 1 m
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
                raise ValueError(f"Obstacle {self.name!r}: {f.name} = {value!r} must be a finite number")
            object.__setattr__(self, f.name, float(value))
        for name in ("length_m", "width_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Obstacle {self.name!r}: {name} = {getattr(self, name)!r} must be > 0")
        if self.radius_m < 0:
            raise ValueError(f"Obstacle {self.name!r}: radius_m = {self.radius_m!r} must be >= 0 "
                             "(0: circumscribed circle)")

    def present(self, t_s: float) -> bool:
        """Whether the obstacle is in the scene at time t (always, unless `track_lifetime`)."""
        return not self.track_lifetime or self.track[0][0] <= t_s <= self.track[-1][0]

    @property
    def appears_s(self) -> float:
        """When the obstacle is first in the scene at t >= 0 [s]: 0, or its track's start with
        `track_lifetime` (where "its initial position" is, for metrics and figures)."""
        return max(self.track[0][0], 0.0) if self.track_lifetime else 0.0

    def centre(self, t_s: float) -> np.ndarray:
        if self.track:
            tr = np.asarray(self.track)
            return np.array([np.interp(t_s, tr[:, 0], tr[:, 1]), np.interp(t_s, tr[:, 0], tr[:, 2])])
        moving = max(t_s - self.start_s, 0.0)
        return np.array([self.x_m + self.vx_mps * moving, self.y_m + self.vy_mps * moving])

    def _track_slope(self, t_s: float) -> np.ndarray:
        """d/dt of the track's (x, y, heading) on the interpolated segment at t; 0 outside the recording."""
        tr = np.asarray(self.track)
        if not tr[0, 0] <= t_s < tr[-1, 0]:
            return np.zeros(3)
        i = int(np.searchsorted(tr[:, 0], t_s, side="right")) - 1
        return (tr[i + 1, 1:] - tr[i, 1:]) / (tr[i + 1, 0] - tr[i, 0])

    def velocity(self, t_s: float) -> np.ndarray:
        if self.track:  # the slope of the interpolated segment; zero outside the recording
            return self._track_slope(t_s)[:2]
        return np.array([self.vx_mps, self.vy_mps]) if t_s >= self.start_s else np.zeros(2)

    def yaw_rate(self, t_s: float) -> float:
        """Heading rate [rad/s]: a track's slope, else 0 (a constant-velocity box keeps its heading)."""
        return float(self._track_slope(t_s)[2]) if self.track else 0.0

    def heading(self, t_s: float) -> float:
        if self.track:
            tr = np.asarray(self.track)
            return float(np.interp(t_s, tr[:, 0], tr[:, 3]))
        return self.heading_rad

    @property
    def slice_radius_m(self) -> float:
        """The radius of the circle around one slice of the box (length / circles x width)."""
        return 0.5 * math.hypot(self.length_m / self.circles, self.width_m)

    @property
    def circle_radius_m(self) -> float:
        """Each controller circle's radius: `radius_m`, or where that is 0 `slice_radius_m`. Derived, not
        stored, so `dataclasses.replace(ob, circles=3)` gets the slices' radius."""
        return self.radius_m or self.slice_radius_m

    def circle_rows(self, t_s: float) -> np.ndarray:
        """(circles, 5) controller rows `(x, y, vx, vy, radius)` at time t: the box's length cut into equal
        slices, one circle on each slice's centre, moving with the box plus its yaw rate x the offset (the
        ends of a turning car move sideways)."""
        along = (np.arange(self.circles) + 0.5) / self.circles * self.length_m - 0.5 * self.length_m
        heading = self.heading(t_s)
        offsets = along[:, None] * np.array([math.cos(heading), math.sin(heading)])
        rows = np.empty((self.circles, 5))
        rows[:, :2] = self.centre(t_s) + offsets
        rows[:, 2:4] = self.velocity(t_s) + self.yaw_rate(t_s) * np.stack([-offsets[:, 1], offsets[:, 0]], 1)
        rows[:, 4] = self.circle_radius_m
        return rows

    def circle_centres(self, t_s: float) -> np.ndarray:
        """(circles, 2) centres of the controller circles at time t (`circle_rows`)."""
        return self.circle_rows(t_s)[:, :2]

    def circle_velocities(self, t_s: float) -> np.ndarray:
        """(circles, 2) velocities of the circle centres at time t (`circle_rows`)."""
        return self.circle_rows(t_s)[:, 2:4]

    def polygon(self, t_s: float) -> np.ndarray:
        """(4, 2) corners of the true shape at time t."""
        return box_corners(self.centre(t_s), self.heading(t_s), self.length_m, self.width_m)


def body_corners_world(x_m: float, y_m: float, psi_rad: float, veh: VehicleParams) -> np.ndarray:
    """(4, 2) world positions of the ego body corners (`VehicleParams.body_corners_m`) at a CoG pose."""
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    local = np.array(veh.body_corners_m, dtype=float)
    return np.array([x_m, y_m]) + local @ np.array([[c, s], [-s, c]])


def front_bumper(x_m: float, y_m: float, psi_rad: float, veh: VehicleParams) -> np.ndarray:
    """(2,) world position of the middle of the ego's front bumper (the sensor of the perception)."""
    ahead = veh.body_centre_ahead_of_cog_m + 0.5 * veh.body_length_m
    return np.array([x_m + ahead * math.cos(psi_rad), y_m + ahead * math.sin(psi_rad)])


def box_corners(centre: np.ndarray, heading_rad: float, length_m: float, width_m: float) -> np.ndarray:
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    hl, hw = 0.5 * length_m, 0.5 * width_m
    local = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
    return centre + local @ np.array([[c, s], [-s, c]])


def point_polygon_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance (n,) from points (n, 2) to a convex polygon (m, 2) (0 inside)."""
    pts = np.atleast_2d(points)
    a, b = poly, np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("nmk,mk->nm", pts[:, None, :] - a, ab) / np.einsum("mk,mk->m", ab, ab), 0, 1)
    closest = a + t[..., None] * ab
    d = np.linalg.norm(pts[:, None, :] - closest, axis=2).min(axis=1)
    cross = ab[:, 0] * (pts[:, None, 1] - a[:, 1]) - ab[:, 1] * (pts[:, None, 0] - a[:, 0])
    inside = np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1)
    return np.where(inside, 0.0, d)


def segments_intersect(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether segment p-q crosses segment a-b (proper or touching)."""
    def orient(u, v, w):
        return (v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0])

    d1, d2, d3, d4 = orient(a, b, p), orient(a, b, q), orient(p, q, a), orient(p, q, b)
    return (d1 * d2 <= 0) and (d3 * d4 <= 0)


#: [m] an occluder all of whose corners lie within this distance of an obstacle's box is that obstacle's
#: own body (`own_body`)
OWN_BODY_MARGIN_M = 0.5


def own_body(occluder: np.ndarray, body: np.ndarray, margin_m: float = OWN_BODY_MARGIN_M) -> bool:
    """Whether the occluder polygon is the body of the obstacle whose (convex) box is `body`: every corner
    of it within `margin_m` of the box. Such an occluder does not hide that obstacle (a parked truck given
    as an occluder and as an [[obstacles]] box of the same shape, as docs/closed_loop.md advises, was never
    seen: its corners lie on its own occluder's edges); it hides everything else."""
    return bool(np.all(point_polygon_distance(np.asarray(occluder, float), body) <= margin_m))


def line_of_sight(eye: np.ndarray, target: np.ndarray, occluders: list[np.ndarray]) -> bool:
    """True when no occluder polygon edge crosses the segment eye-target."""
    for poly in occluders:
        for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
            if segments_intersect(eye, target, a, b):
                return False
    return True


@dataclass
class Perception:
    """Latched perception of the obstacles (module docstring)."""

    obstacles: list[Obstacle]
    reveal: str = "ttc"  # one of REVEAL_KINDS
    reveal_ttc_s: float = 2.0
    reveal_distance_m: float = 60.0
    occluders: list[np.ndarray] = field(default_factory=list)
    together: bool = False  # reveal every obstacle once the first one is revealed
    body: VehicleParams = field(default_factory=VehicleParams)  # the ego body: its front bumper is the sensor
    seen_at_s: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.reveal not in REVEAL_KINDS:
            raise ValueError(f"reveal = {self.reveal!r}: must be one of {', '.join(REVEAL_KINDS)}")

    def _revealed(self, ob: Obstacle, t_s: float, ego_xy: np.ndarray, psi: float, speed: float) -> bool:
        centre = ob.centre(t_s)
        if self.reveal == "always":
            return True
        if self.reveal == "distance":
            return float(np.linalg.norm(centre - ego_xy)) <= self.reveal_distance_m
        heading = np.array([math.cos(psi), math.sin(psi)])
        front = front_bumper(float(ego_xy[0]), float(ego_xy[1]), psi, self.body)
        if self.reveal == "visible":
            body = ob.polygon(t_s)
            others = [o for o in self.occluders if not own_body(o, body)]
            return any(line_of_sight(front, c, others) for c in body)
        ttc = time_to_collision(front, heading, speed, ob, t_s, 0.5 * self.body.body_width_m)
        return ttc <= self.reveal_ttc_s

    def perceive(self, t_s: float, ego_xy: np.ndarray, psi: float, speed: float) -> np.ndarray:
        """Rows (n, 5) `(x, y, vx, vy, radius)` of the obstacles perceived at time t (latched), one per
        controller circle (`Obstacle.circles`)."""
        rows = []
        here = [ob for ob in self.obstacles if ob.present(t_s)]
        for ob in here:
            if ob.name not in self.seen_at_s and self._revealed(ob, t_s, ego_xy, psi, speed):
                self.seen_at_s[ob.name] = t_s
                if self.together:  # those in the scene now; one that enters later has its own reveal
                    for other in here:
                        self.seen_at_s.setdefault(other.name, t_s)
        for ob in here:
            if ob.name in self.seen_at_s:
                rows += ob.circle_rows(t_s).tolist()
        return np.array(rows, dtype=float).reshape(-1, 5)


def time_to_collision(front: np.ndarray, heading: np.ndarray, speed: float, ob: Obstacle,
                      t_s: float, half_width_m: float = 0.5 * VehicleParams().body_width_m) -> float:
    """Longitudinal gap from the ego front bumper to the obstacle's near face over the closing speed [s].

    An obstacle wholly behind the front bumper is not ahead: inf (an overtaking car or one already passed
    revealed everything at t = 0 with `together`). One level with the bumper is 0 only where it overlaps
    the car's width (`half_width_m` either side of the heading line), else inf (a parked car beside)."""
    corners = ob.polygon(t_s)
    along = (corners - front) @ heading
    gap = float(np.min(along))
    closing = speed - float(ob.velocity(t_s) @ heading)
    if float(np.max(along)) < 0:
        return math.inf
    if gap <= 0:
        lateral = (corners - front) @ np.array([-heading[1], heading[0]])
        beside = float(np.min(lateral)) > half_width_m or float(np.max(lateral)) < -half_width_m
        return math.inf if beside else 0.0
    return gap / closing if closing > 1e-6 else math.inf
