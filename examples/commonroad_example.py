"""Build a CommonRoad scenario with commonroad-io's own API: a curved two-lane road (one lane each way), a
parked car in the ego's lane and an oncoming car in the other lane, and a planning problem.

    python examples/commonroad_example.py examples/curve_oncoming.xml
    mmppi run examples/curve_oncoming.xml --controller mmppi

Needs commonroad-io (pip install 'mmppi[commonroad]').
"""

from __future__ import annotations

import sys

import numpy as np
from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
from commonroad.common.util import Interval
from commonroad.geometry.shape import Rectangle
from commonroad.planning.goal import GoalRegion
from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
from commonroad.prediction.prediction import TrajectoryPrediction
from commonroad.scenario.lanelet import Lanelet, LaneletNetwork, LaneletType
from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType, StaticObstacle
from commonroad.scenario.scenario import Location, Scenario, ScenarioID
from commonroad.scenario.state import CustomState, InitialState
from commonroad.scenario.trajectory import Trajectory

LANE_M = 3.5
DT_S = 0.1


def centre_line(n: int = 301) -> tuple[np.ndarray, np.ndarray]:
    """A 60 m straight, a 90 m left arc of radius 150 m, a 100 m straight: points (n, 2), headings (n,)."""
    s = np.linspace(0.0, 250.0, n)
    pts, psi = np.zeros((n, 2)), np.zeros(n)
    for i, si in enumerate(s):
        if si <= 60.0:
            pts[i], psi[i] = (si, 0.0), 0.0
        elif si <= 150.0:
            a = (si - 60.0) / 150.0
            pts[i], psi[i] = (60.0 + 150.0 * np.sin(a), 150.0 * (1 - np.cos(a))), a
        else:
            a = 90.0 / 150.0
            x0, y0 = 60.0 + 150.0 * np.sin(a), 150.0 * (1 - np.cos(a))
            pts[i], psi[i] = (x0 + (si - 150.0) * np.cos(a), y0 + (si - 150.0) * np.sin(a)), a
    return pts, psi


def build(out: str) -> None:
    pts, psi = centre_line()
    normal = np.c_[-np.sin(psi), np.cos(psi)]
    ego_lane = Lanelet(
        pts + 0.5 * LANE_M * normal,
        pts,
        pts - 0.5 * LANE_M * normal,
        1,
        adjacent_left=2,
        adjacent_left_same_direction=False,
        lanelet_type={LaneletType.URBAN},
    )
    # the oncoming lane runs the other way: its points reversed; its left bound (in its own direction) is the
    # line it shares with the ego lane, its right bound the road's outer edge
    other = pts + LANE_M * normal
    oncoming = Lanelet(
        (other - 0.5 * LANE_M * normal)[::-1],
        other[::-1],
        (other + 0.5 * LANE_M * normal)[::-1],
        2,
        adjacent_left=1,
        adjacent_left_same_direction=False,
        lanelet_type={LaneletType.URBAN},
    )
    network = LaneletNetwork()
    network.add_lanelet(ego_lane)
    network.add_lanelet(oncoming)
    scenario = Scenario(dt=DT_S, scenario_id=ScenarioID(country_id="ZAM", map_name="CurveOncoming", map_id=1))
    scenario.add_objects(network)
    # a small broken-down car in the ego lane, 95 m along the road (in the arc)
    i = int(np.searchsorted(np.linspace(0, 250, len(pts)), 95.0))
    scenario.add_objects(
        StaticObstacle(
            10,
            ObstacleType.PARKED_VEHICLE,
            Rectangle(3.0, 1.6),
            InitialState(
                time_step=0,
                position=pts[i],
                orientation=psi[i],
                velocity=0.0,
                acceleration=0.0,
                yaw_rate=0.0,
                slip_angle=0.0,
            ),
        )
    )
    # an oncoming car in the other lane at 12 m/s, starting 230 m along the road
    s_on = 230.0 - 12.0 * DT_S * np.arange(0, 121)
    on_pts = np.c_[
        np.interp(s_on, np.linspace(0, 250, len(pts)), other[:, 0]),
        np.interp(s_on, np.linspace(0, 250, len(pts)), other[:, 1]),
    ]
    on_psi = np.interp(s_on, np.linspace(0, 250, len(pts)), psi) + np.pi
    shape = Rectangle(4.5, 1.9)
    states = [
        CustomState(time_step=k, position=on_pts[k], orientation=on_psi[k], velocity=12.0)
        for k in range(1, len(s_on))
    ]
    scenario.add_objects(
        DynamicObstacle(
            11,
            ObstacleType.CAR,
            shape,
            InitialState(
                time_step=0,
                position=on_pts[0],
                orientation=on_psi[0],
                velocity=12.0,
                acceleration=0.0,
                yaw_rate=0.0,
                slip_angle=0.0,
            ),
            TrajectoryPrediction(Trajectory(1, states), shape),
        )
    )
    ego = InitialState(
        time_step=0,
        position=pts[0],
        orientation=0.0,
        velocity=15.0,
        acceleration=0.0,
        yaw_rate=0.0,
        slip_angle=0.0,
    )
    goal = GoalRegion(
        [CustomState(time_step=Interval(0, 120), position=Rectangle(5.0, LANE_M, pts[-20], psi[-20]))]
    )
    CommonRoadFileWriter(
        scenario,
        PlanningProblemSet([PlanningProblem(1, ego, goal)]),
        author="mmppi example",
        affiliation="mmppi",
        source="examples/commonroad_example.py",
        tags=set(),
        location=Location(),
    ).write_to_file(out, OverwriteExistingFile.ALWAYS)


if __name__ == "__main__":
    build(sys.argv[1] if len(sys.argv) > 1 else "curve_oncoming.xml")
