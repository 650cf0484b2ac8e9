"""CommonRoad scenarios in and out (scenarios/commonroad_io.py) and recorded obstacle tracks."""

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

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
