"""CommonRoad scenarios in and out (scenarios/commonroad_io.py) and recorded obstacle tracks."""

import dataclasses
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from model.params import VehicleParams
from model.path import ReferencePath
from scenarios import catalog
from scenarios.world import Obstacle

ROOT = Path(__file__).parents[1]


def test_an_obstacle_follows_its_recorded_track():
    ob = Obstacle(
        "car", 0.0, 0.0, track=((0.0, 0.0, 0.0, 0.0), (2.0, 20.0, 0.0, 0.0), (4.0, 20.0, 10.0, 1.5))
    )
    assert np.allclose(ob.centre(1.0), [10.0, 0.0]) and np.allclose(ob.velocity(1.0), [10.0, 0.0])
    assert np.allclose(ob.centre(3.0), [20.0, 5.0]) and np.allclose(ob.velocity(3.0), [0.0, 5.0])
    assert ob.heading(3.0) == pytest.approx(0.75)
    assert np.allclose(ob.centre(9.0), [20.0, 10.0]) and np.all(ob.velocity(9.0) == 0)  # held at the end
    with pytest.raises(ValueError, match="times must rise"):
        Obstacle("bad", 0.0, 0.0, track=((0.0, 0, 0, 0), (0.0, 1, 0, 0)))
    with pytest.raises(ValueError, match="track"):
        Obstacle("bad", 0.0, 0.0, track=((0.0, 0, 0),))


cr = pytest.importorskip("commonroad")
from scenarios.commonroad_io import export_commonroad, fit_path, load_commonroad, write_solution  # noqa: E402


def test_fit_recovers_lines_and_arcs_and_refuses_what_needs_more_pieces():
    ref = ReferencePath.from_pieces(
        [(40.0, 0.0), (60.0, 1 / 80), (50.0, -1 / 120)], x0_m=3.0, y0_m=-2.0, psi0_rad=0.3
    )
    s = np.linspace(0.0, 150.0, 301)
    x, y, _ = ref.point(s)
    path, deviation = fit_path(np.c_[x, y])
    assert deviation < 0.01
    wiggle = np.c_[s, 3.0 * np.sin(s / 8.0)]  # a slalom: far more than four constant-curvature pieces
    _, deviation = fit_path(wiggle)
    assert deviation > 0.25


ROUND_TRIP = [n for n in catalog.available() if not catalog.load(n).occluders]


@pytest.mark.parametrize("name", ROUND_TRIP)
def test_export_then_import_gives_the_same_scenario(name, tmp_path):
    ours = catalog.load(name)
    notes = export_commonroad(ours, tmp_path / f"{name}.xml")
    back = catalog.load(str(tmp_path / f"{name}.xml"))
    assert any("friction" in n for n in notes)
    s = np.linspace(0.0, min(ours.speed_mps * ours.duration_s, 300.0), 61)
    a, b = np.c_[ours.path.point(s)[:2]].T, np.c_[back.path.point(s)[:2]].T
    assert np.abs(a - b).max() < 0.05, name
    assert back.path.left_edge_m == pytest.approx(ours.path.left_edge_m, abs=0.02)
    assert back.path.right_edge_m == pytest.approx(ours.path.right_edge_m, abs=0.02)
    assert back.ego_y_m == pytest.approx(ours.ego_y_m, abs=0.02)
    assert back.speed_mps == pytest.approx(ours.speed_mps, rel=1e-4)
    assert back.duration_s == pytest.approx(ours.duration_s, abs=0.1)
    if math.isfinite(ours.goal_s_m):
        assert back.goal_s_m == pytest.approx(ours.goal_s_m, abs=0.1)
    assert len(back.obstacles) == len(ours.obstacles)
    for o, p in zip(ours.obstacles, back.obstacles, strict=True):
        for t in (0.0, 1.5, 4.0):
            assert np.allclose(o.centre(t), p.centre(t), atol=0.05), (name, o.name, t)
        assert p.length_m == pytest.approx(o.length_m) and p.width_m == pytest.approx(o.width_m)


def _example(tmp_path):
    spec = importlib.util.spec_from_file_location(
        "commonroad_example", ROOT / "examples" / "commonroad_example.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "curve.xml"
    module.build(str(out))
    return out


def test_a_curved_two_way_road_built_with_commonroad_io(tmp_path):
    sc = load_commonroad(_example(tmp_path))
    assert sc.path.left_edge_m == pytest.approx(5.25, abs=0.01)  # the oncoming lane's outer edge
    assert sc.path.right_edge_m == pytest.approx(-1.75, abs=0.01)
    assert len(sc.path.segments) <= 4 and sc.path.segments[:, 4].max() == pytest.approx(1 / 150, rel=0.02)
    parked, oncoming = sc.obstacles
    assert not parked.track and np.all(parked.velocity(3.0) == 0)
    assert oncoming.track and np.linalg.norm(oncoming.velocity(3.0)) == pytest.approx(12.0, rel=0.02)
    assert sc.reveal == "always" and math.isfinite(sc.goal_s_m) and sc.speed_mps == 15.0


def test_the_example_file_in_examples_is_what_the_builder_writes(tmp_path):
    shipped = load_commonroad(ROOT / "examples" / "curve_oncoming.xml")
    fresh = load_commonroad(_example(tmp_path))
    assert np.allclose(shipped.path.segments, fresh.path.segments, atol=1e-6)
    assert [o.name for o in shipped.obstacles] == [o.name for o in fresh.obstacles]


def test_closed_loop_on_a_commonroad_file_and_its_solution(tmp_path):
    from commonroad.common.solution import CommonRoadSolutionReader

    from scenarios.closed_loop import run_closed_loop

    xml = _example(tmp_path)
    res = run_closed_loop(catalog.load(str(xml)), "mmppi", samples=512, seed=0)
    assert not res.summary["collision"] and not res.summary["off_road"], res.summary
    out = write_solution(xml, res.trace, tmp_path / "solution.xml")
    solution = CommonRoadSolutionReader.open(str(out))
    states = solution.planning_problem_solutions[0].trajectory.state_list
    assert len(states) == int(res.trace["t_s"][-1] / 0.1) + 1
    assert np.allclose(states[0].position, [res.trace["x_m"][0], res.trace["y_m"][0]], atol=1e-6)


def _write(tmp_path, edit):
    """The example file with `edit(scenario, problems)` applied, written back."""
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile

    scenario, problems = CommonRoadFileReader(str(_example(tmp_path))).open()
    edit(scenario, problems)
    out = tmp_path / "edited.xml"
    CommonRoadFileWriter(
        scenario, problems, author="t", affiliation="t", source="t", tags=set()
    ).write_to_file(str(out), OverwriteExistingFile.ALWAYS)
    return out


def test_a_map_in_utm_coordinates_is_re_centred_and_its_solution_moved_back(tmp_path):
    from commonroad.common.solution import CommonRoadSolutionReader

    utm = np.array([512300.0, 5403700.0])  # where a real map puts its lanelets
    near = load_commonroad(_example(tmp_path))
    far_xml = _write(tmp_path, lambda sc, pp: (sc.translate_rotate(utm, 0.0), pp.translate_rotate(utm, 0.0)))
    far = load_commonroad(far_xml)
    shift = utm - [512000.0, 5404000.0]  # the whole kilometres are taken off, the rest stays
    assert np.allclose(far.path.segments[0, 1:3], shift)  # the path starts at the ego, 300 m from (0, 0)
    s = np.linspace(0.0, 200.0, 41)  # the file keeps fewer digits far out: the fit moves a bit
    gap = np.column_stack(far.path.point(s)[:2]) - np.column_stack(near.path.point(s)[:2]) - shift
    assert np.abs(gap).max() < 0.01
    for a, b in zip(near.obstacles, far.obstacles, strict=True):
        for t in (0.0, 2.0, 5.0):
            assert np.allclose(b.centre(t), a.centre(t) + shift, atol=1e-3), (a.name, t)
    assert "512000, 5404000" in far.facts["frame"] and "frame" not in near.facts
    notes = " | ".join(export_commonroad(far, tmp_path / "back.xml"))
    assert "re-centred frame" in notes and "512000, 5404000" in notes
    off = _write(tmp_path, lambda sc, pp: (sc.translate_rotate(utm, 0.0),
                                           pp.translate_rotate(utm + [0.0, 40.0], 0.0)))
    with pytest.raises(ValueError, match=r"initial position \[512300.0, 5403740.0\] lies on no lanelet"):
        load_commonroad(off)  # the file's own coordinates, not the re-centred ones
    from scenarios.closed_loop import run_closed_loop
    from scenarios.figures import road_centre_y

    short = dataclasses.replace(far, duration_s=1.0)
    res = run_closed_loop(short, "mppi", samples=64, seed=0)
    assert res.summary["frame"] == far.facts["frame"]  # the trace's positions say which frame they are in
    mid = 0.5 * (far.path.left_edge_m + far.path.right_edge_m)  # views centre on the road there, not y = 0
    assert road_centre_y(far, 310.0, -300.0, 100.0) == pytest.approx(-300.0 + mid, abs=0.1)
    t = np.linspace(0.0, 2.0, 41)
    trace = {"t_s": t, "x_m": 10 * t, "y_m": 1 + 0 * t, "psi_rad": 0 * t, "vx_mps": 10 + 0 * t,
             "vy_mps": 0 * t, "r_radps": 0 * t, "steer_rad": 0 * t, "sideslip_rad": 0 * t}
    states = CommonRoadSolutionReader.open(str(write_solution(far_xml, trace, tmp_path / "sol.xml"))) \
        .planning_problem_solutions[0].trajectory.state_list
    assert np.allclose(states[10].position, [512000.0 + 10.0, 5404000.0 + 1.0], atol=1e-6)  # t = 1 s


def test_a_shape_we_cannot_represent_is_named(tmp_path):
    from commonroad.geometry.shape import Polygon
    from commonroad.scenario.obstacle import ObstacleType, StaticObstacle
    from commonroad.scenario.state import InitialState

    def add_polygon(scenario, problems):
        scenario.add_objects(
            StaticObstacle(
                77,
                ObstacleType.PARKED_VEHICLE,
                Polygon(np.array([[0, 0], [2, 0], [1, 1.5]], float)),
                InitialState(time_step=0, position=np.array([50.0, 0.0]), orientation=0.0, velocity=0.0),
            )
        )

    with pytest.raises(ValueError, match="obstacle 77: shape Polygon"):
        catalog.load(str(_write(tmp_path, add_polygon)))


def test_a_fork_in_the_route_is_named(tmp_path):
    from commonroad.scenario.lanelet import Lanelet

    def fork(scenario, problems):
        net = scenario.lanelet_network
        a = net.find_lanelet_by_id(1)
        for new in (30, 31):
            shift = np.array([a.center_vertices[-1, 0] - a.center_vertices[0, 0] + 1.0, 0.0])
            net.add_lanelet(
                Lanelet(a.left_vertices + shift, a.center_vertices + shift, a.right_vertices + shift, new)
            )
        a.successor = [30, 31]

    with pytest.raises(ValueError, match="lanelet 1 has 2 successors"):
        catalog.load(str(_write(tmp_path, fork)))


# --- small files built with commonroad-io's API: one straight lane along +x, centre line at y = 0 -------
def _straight_file(tmp_path, ego_x=0.0, ego_step=0, ego_heading=0.0, obstacles=(), xs=(0, 50, 100, 150, 200),
                   goal=None):
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import Interval
    from commonroad.geometry.shape import Rectangle
    from commonroad.planning.goal import GoalRegion
    from commonroad.planning.planning_problem import PlanningProblem, PlanningProblemSet
    from commonroad.scenario.lanelet import Lanelet, LaneletNetwork, LaneletType
    from commonroad.scenario.scenario import Location, Scenario, ScenarioID
    from commonroad.scenario.state import CustomState, InitialState

    pts = np.c_[np.asarray(xs, float), np.zeros(len(xs))]
    net = LaneletNetwork()
    net.add_lanelet(Lanelet(pts + [0, 1.75], pts, pts - [0, 1.75], 1, lanelet_type={LaneletType.URBAN}))
    sc = Scenario(dt=0.1, scenario_id=ScenarioID(country_id="ZAM", map_name="Test", map_id=1))
    sc.add_objects(net)
    for ob in obstacles:
        sc.add_objects(ob)
    ego = InitialState(time_step=ego_step, position=np.array([ego_x, 0.0]), orientation=ego_heading,
                       velocity=10.0, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)
    goal = goal or GoalRegion([CustomState(time_step=Interval(ego_step, ego_step + 100),
                                           position=Rectangle(5.0, 3.5, np.array([180.0, 0.0]), 0.0))])
    out = tmp_path / "straight.xml"
    CommonRoadFileWriter(sc, PlanningProblemSet([PlanningProblem(1, ego, goal)]), author="t", affiliation="t",
                         source="t", tags=set(), location=Location()).write_to_file(
        str(out), OverwriteExistingFile.ALWAYS)
    return out


def _car(oid, x0_m, speed_mps, first_step, n_steps):
    """A car driving along +x from x0 at `first_step` for `n_steps` steps of 0.1 s, then gone."""
    from commonroad.geometry.shape import Rectangle
    from commonroad.prediction.prediction import TrajectoryPrediction
    from commonroad.scenario.obstacle import DynamicObstacle, ObstacleType
    from commonroad.scenario.state import CustomState, InitialState
    from commonroad.scenario.trajectory import Trajectory

    shape = Rectangle(4.5, 1.9)
    init = InitialState(time_step=first_step, position=np.array([x0_m, 0.0]), orientation=0.0,
                        velocity=speed_mps, acceleration=0.0, yaw_rate=0.0, slip_angle=0.0)
    states = [CustomState(time_step=first_step + k, position=np.array([x0_m + speed_mps * 0.1 * k, 0.0]),
                          orientation=0.0, velocity=speed_mps) for k in range(1, n_steps + 1)]
    return DynamicObstacle(oid, ObstacleType.CAR, shape, init,
                           TrajectoryPrediction(Trajectory(first_step + 1, states), shape))


@pytest.mark.parametrize("ego_x", [40.0, 60.0])
def test_the_path_starts_at_the_ego_on_either_side_of_a_vertex(ego_x, tmp_path):
    sc = load_commonroad(_straight_file(tmp_path, ego_x=ego_x))  # vertices every 50 m
    assert np.allclose(sc.path.point(0.0)[:2], [ego_x, 0.0], atol=1e-6)
    assert sc.goal_s_m == pytest.approx(180.0 - ego_x, abs=0.05)


def test_recorded_cars_exist_only_while_recorded(tmp_path):
    from commonroad.common.file_reader import CommonRoadFileReader

    xml = _straight_file(tmp_path, obstacles=[_car(20, 120.0, 10.0, 50, 30), _car(21, 20.0, 10.0, 0, 20)])
    truth, _ = CommonRoadFileReader(str(xml)).open()
    ours = {o.name: o for o in load_commonroad(xml).obstacles}
    for oid in (20, 21):
        ob = ours[f"car-{oid}"]
        for t in (0.0, 1.0, 2.5, 6.0, 9.0):
            occ = truth.obstacle_by_id(oid).occupancy_at_time(round(t / 0.1))
            assert ob.present(t) == (occ is not None), (oid, t)
            if occ is not None:
                assert np.allclose(ob.centre(t), occ.shape.center, atol=1e-9)
    from scenarios.metrics import clearance_m
    from scenarios.world import Perception

    gone = ours["car-21"]  # left at 2 s: neither seen nor collided with afterwards, where it stopped
    assert clearance_m(40.0, 0.0, 0.0, 3.0, [gone], VehicleParams()) == math.inf
    assert clearance_m(40.0, 0.0, 0.0, 1.9, [gone], VehicleParams()) < 0
    seen = Perception([gone], reveal="always").perceive(3.0, np.array([0.0, 0.0]), 0.0, 10.0)
    assert seen.shape == (0, 5)


def test_a_rectangles_own_orientation_and_offset_are_kept(tmp_path):
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.geometry.shape import Rectangle
    from commonroad.scenario.obstacle import ObstacleType, StaticObstacle
    from commonroad.scenario.state import InitialState

    def parked(oid, x, shape, heading=0.0):
        return StaticObstacle(oid, ObstacleType.PARKED_VEHICLE, shape,
                              InitialState(time_step=0, position=np.array([x, 0.0]), orientation=heading,
                                           velocity=0.0))

    xml = _straight_file(tmp_path, obstacles=[
        parked(40, 100.0, Rectangle(4.0, 1.8, orientation=math.pi / 2)),  # across the lane
        parked(41, 140.0, Rectangle(4.0, 1.8, center=np.array([2.0, 0.5])), heading=0.3)])
    truth, _ = CommonRoadFileReader(str(xml)).open()
    for ob in load_commonroad(xml).obstacles:
        want = truth.obstacle_by_id(int(ob.name.rsplit("-", 1)[1])).occupancy_at_time(0).shape.vertices[:4]
        got = ob.polygon(0.0)
        # the same box: every corner of one is a corner of the other
        assert all(np.min(np.linalg.norm(got - w, axis=1)) < 1e-9 for w in want), ob.name


def test_a_problem_that_starts_later_counts_time_from_its_start(tmp_path):
    from commonroad.common.file_reader import CommonRoadFileReader
    from commonroad.common.solution import CommonRoadSolutionReader

    xml = _straight_file(tmp_path, ego_step=20, obstacles=[_car(30, 50.0, 10.0, 0, 100)])
    truth, _ = CommonRoadFileReader(str(xml)).open()
    sc = load_commonroad(xml)
    at_start = truth.obstacle_by_id(30).occupancy_at_time(20).shape.center
    assert np.allclose(sc.obstacles[0].centre(0.0), at_start)
    assert sc.duration_s == pytest.approx(10.0)
    t = np.linspace(0.0, 3.0, 61)
    trace = {"t_s": t, "x_m": 10 * t, "y_m": 0 * t, "psi_rad": 0 * t, "vx_mps": 10 + 0 * t, "vy_mps": 0 * t,
             "r_radps": 0 * t, "steer_rad": 0 * t, "sideslip_rad": 0 * t}
    states = CommonRoadSolutionReader.open(str(write_solution(xml, trace, tmp_path / "sol.xml"))) \
        .planning_problem_solutions[0].trajectory.state_list
    assert [states[0].time_step, states[-1].time_step] == [20, 50]


def test_a_lanelet_goal_is_the_goal_lanelets_centre(tmp_path):
    from commonroad.common.util import Interval
    from commonroad.geometry.shape import Polygon, ShapeGroup
    from commonroad.planning.goal import GoalRegion
    from commonroad.scenario.state import CustomState

    # the file keeps the lanelet's id, and commonroad-io reads the goal back as the lanelet's polygon
    box = Polygon(np.array([[0.0, -1.75], [200.0, -1.75], [200.0, 1.75], [0.0, 1.75]]))
    goal = GoalRegion([CustomState(time_step=Interval(0, 100), position=ShapeGroup([box]))],
                      lanelets_of_goal_position={0: [1]})
    sc = load_commonroad(_straight_file(tmp_path, ego_x=20.0, goal=goal))
    assert sc.goal_s_m == pytest.approx(80.0, abs=0.05)  # lanelet 1 spans x = 0-200 m: its centre


def test_a_start_orientation_off_the_lane_is_reported(tmp_path):
    with pytest.warns(UserWarning, match=r"\+0.500 rad off the lane"):
        load_commonroad(_straight_file(tmp_path, ego_heading=0.5))


@pytest.mark.parametrize("edges, moved", [((3.5, -3.5), 0.0), ((4.0, -2.0), -0.125)])
def test_export_centres_a_lane_on_the_path(edges, moved, tmp_path):
    ours = catalog.load("dlc-ttc2.0")
    road = ReferencePath(ours.path.segments, left_edge_m=edges[0], right_edge_m=edges[1])
    notes = export_commonroad(dataclasses.replace(ours, path=road), tmp_path / "e.xml")
    back = load_commonroad(tmp_path / "e.xml")
    s = np.linspace(0.0, 200.0, 41)
    offset = [back.path.lateral_offset(*road.point(float(si))[:2], float(si)) for si in s]
    assert np.allclose(offset, -moved, atol=0.02)
    assert any("lane centre" in n for n in notes) == (moved != 0.0)


def test_export_keeps_a_recorded_cars_lifetime(tmp_path):
    xml = _straight_file(tmp_path, obstacles=[_car(20, 120.0, 10.0, 50, 30), _car(21, 20.0, 10.0, 0, 20)])
    sc = load_commonroad(xml)
    export_commonroad(sc, tmp_path / "again.xml")
    back = load_commonroad(tmp_path / "again.xml").obstacles  # in the same order, renumbered
    for ob, again in zip(sc.obstacles, back, strict=True):  # was present, parked, before it entered and after
        for t in (0.0, 1.0, 3.0, 6.0, 9.0):
            assert again.present(t) == ob.present(t), (ob.name, t)


def test_a_perception_fault_with_road_users_that_come_and_go(tmp_path):
    from scenarios.closed_loop import run_closed_loop
    from scenarios.faults import Faults

    xml = _straight_file(tmp_path, obstacles=[_car(20, 120.0, 10.0, 50, 30), _car(21, 20.0, 10.0, 0, 20)])
    sc = dataclasses.replace(load_commonroad(xml), duration_s=6.0)
    res = run_closed_loop(sc, "mppi", samples=64, seed=0, faults=Faults(dropout_s=0.2))  # zip() raised
    assert res.summary["end"] != "plant_failure"


def test_export_says_what_it_drops(tmp_path):
    ours = catalog.load("dlc-ttc2.0")
    box = dataclasses.replace(ours.obstacles[0], radius_m=3.0)
    cut = dataclasses.replace(ours.obstacles[1], circles=2)
    from scenarios.faults import Faults

    changed = dataclasses.replace(ours, obstacles=(box, cut, *ours.obstacles[2:]), ego_y_m=0.5,
                                  faults=Faults(state_noise=True))
    notes = " | ".join(export_commonroad(changed, tmp_path / "e.xml"))
    for part in ("faults {'state_noise': True} dropped",
                 f"(radius_m, circles) of {box.name}, {cut.name} dropped", "+0.50 m off the path"):
        assert part in notes, notes
