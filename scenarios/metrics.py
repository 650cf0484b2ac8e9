"""Safety metrics of a closed-loop run, evaluated on the plant state (also usable on crafted traces).

* `clearance_m`: smallest gap [m] between the ego collision circles (the controller's own body model,
  derived from the body size: `VehicleParams.ego_circle_offsets_m`, `ego_radius_m`) and the obstacles'
  *true* shapes; < 0 is a collision.
* `off_road`: a corner of the true ego body (`VehicleParams.body_corners_m`) beyond a road edge.
* `StopDetector`: stopped once the speed stays below `STOP_SPEED_MPS` for `STOP_HOLD_S`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.params import VehicleParams
from model.path import ReferencePath
from scenarios.world import Obstacle, body_corners_world, point_polygon_distance

STOP_SPEED_MPS, STOP_HOLD_S = 0.1, 0.5


def ego_circles(x: float, y: float, psi: float, veh: VehicleParams) -> tuple[np.ndarray, float]:
    """Centres (n, 2) and radius [m] of the ego collision circles at pose (x, y, psi)."""
    c, s = math.cos(psi), math.sin(psi)
    offs = np.array(veh.ego_circle_offsets_m)
    return np.stack([x + offs * c, y + offs * s], axis=1), veh.ego_radius_m


def clearance_m(x: float, y: float, psi: float, t_s: float, obstacles: tuple[Obstacle, ...] | list[Obstacle],
                veh: VehicleParams) -> float:
    """Smallest ego-circle to true-shape gap [m] at time t (inf without obstacles); < 0: collision."""
    centres, radius = ego_circles(x, y, psi, veh)
    gaps = [float(point_polygon_distance(centres, ob.polygon(t_s)).min()) - radius for ob in obstacles]
    return min(gaps, default=math.inf)


def off_road(x: float, y: float, psi: float, path: ReferencePath, s_guess_m: float,
             veh: VehicleParams | None = None) -> bool:
    """Whether a corner of the ego body is beyond a road edge (lateral offsets from the path)."""
    corners = body_corners_world(x, y, psi, veh or VehicleParams())
    s_here = path.project(x, y, s_guess_m)
    offsets = [path.lateral_offset(cx, cy, s_here) for cx, cy in corners]
    return max(offsets) > path.left_edge_m or min(offsets) < path.right_edge_m


@dataclass
class StopDetector:
    """Feed (t, speed) samples; `stopped` once the speed stayed below the threshold for the hold time."""

    since_s: float | None = None
    stopped: bool = False

    def update(self, t_s: float, speed_mps: float) -> bool:
        if speed_mps < STOP_SPEED_MPS:
            self.since_s = t_s if self.since_s is None else self.since_s
            self.stopped = self.stopped or t_s - self.since_s >= STOP_HOLD_S
        else:
            self.since_s = None
        return self.stopped
