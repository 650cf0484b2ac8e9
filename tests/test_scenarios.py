"""Built-in scenarios: they load, and each stated premise holds for the plant (open-loop probes)."""

import numpy as np
import pytest

from model.params import Limits
from scenarios import catalog
from scenarios.feasibility import lateral_escapes, probe
from scenarios.metrics import STOP_HOLD_S
from scenarios.world import Obstacle, Perception, line_of_sight, point_polygon_distance

D_OBS = Limits().safe_dist_obstacle_m
# fact key -> (probe action, what the outcome must satisfy)
FACTS = {
    "stop_before_first": ("brake", lambda o: o.stopped and not o.collision),
    "safe_stop_before_first": ("brake", lambda o: o.stopped and o.min_clearance_m >= D_OBS),
    "no_stop_before_first": ("brake", lambda o: o.collision),
    "brake_collides": ("brake", lambda o: o.collision),
    "hold_collides": ("hold", lambda o: o.collision),
    "accel_passes": ("accel", lambda o: not o.collision and o.min_clearance_m > 0.1),
    "swerve_passes": ("swerve", lambda o: o.escaped),
}
CASES = [(name, fact) for name in catalog.available() for fact in catalog.load(name).facts
         if fact in FACTS]


def test_reference_scenarios_exist_and_every_fact_is_checked():
    names = set(catalog.available())
    assert {"dlc-ttc2.0", "dlc-ttc1.7", "occlusion", "dlc-low-mu", "curve"} <= names
    curve = catalog.load("curve")
    assert np.any(curve.path.segments[:, 4] != 0)  # something is not a straight road
    checked = set(FACTS) | {"escapes_collide"}
    assert checked == set(catalog.KNOWN_FACTS)  # the loader warns about any other key
    for name in names:
        assert set(catalog.load(name).facts) <= checked, f"{name} states a fact no test checks"


@pytest.mark.parametrize("name, fact", CASES)
def test_stated_fact_holds_for_the_plant(name, fact):
    scenario = catalog.load(name)
    action, holds = FACTS[fact]
    outcome = probe(scenario, action)
    assert outcome.reveal_s is not None, "the obstacles were never revealed"
    assert holds(outcome), f"{name}: {scenario.facts[fact]!r} does not hold: {outcome}"


def test_occlusion_every_lateral_escape_collides():
    scenario = catalog.load("occlusion")
    assert "escapes_collide" in scenario.facts
    escapes = lateral_escapes(scenario, n_targets=7)
    lo, hi = min(e.target_m for e in escapes), max(e.target_m for e in escapes)
    assert lo < -0.9 and hi > 0.9  # the whole width of the lane, at full friction and at the wary split
    for escape in escapes:
        outcome = probe(scenario, "escape", escape=escape)
        assert not outcome.escaped, f"{escape} escapes: {outcome}"


@pytest.mark.parametrize("name", ["dlc-ttc2.0", "dlc-low-mu"])
def test_a_stop_can_be_confirmed_before_the_run_ends(name):
    scenario = catalog.load(name)
    outcome = probe(scenario, "brake")
    assert outcome.stop_s is not None
    assert scenario.duration_s >= outcome.stop_s + STOP_HOLD_S + 1.0, (scenario.duration_s, outcome.stop_s)


@pytest.mark.parametrize("name", catalog.available())
def test_a_run_at_half_speed_from_the_reveal_reaches_the_goal_before_the_run_ends(name):
    # a safe but slow resolution (brake, then pass) must not end as a timeout: the run lasts until a car
    # that slowed to half its initial speed at the reveal and held it reaches the goal
    scenario = catalog.load(name)
    outcome = probe(scenario, "hold", duration_s=min(scenario.duration_s, 8.0))
    assert outcome.reveal_s is not None
    s_reveal_m = scenario.speed_mps * outcome.reveal_s  # straight ahead at the initial speed, from s = 0
    needed_s = outcome.reveal_s + (scenario.goal_s_m - s_reveal_m) / (0.5 * scenario.speed_mps)
    assert scenario.duration_s >= needed_s, (scenario.duration_s, needed_s)


def test_low_mu_is_the_high_friction_double_lane_change_at_60_kmh():
    low, high = catalog.load("dlc-low-mu"), catalog.load("dlc-ttc2.0")
    assert [(o.x_m, o.y_m, o.length_m, o.width_m) for o in low.obstacles] == \
        [(o.x_m, o.y_m, o.length_m, o.width_m) for o in high.obstacles]
    assert low.speed_mps == pytest.approx(60 / 3.6, abs=0.01) and low.reveal_ttc_s == high.reveal_ttc_s
    assert low.mu < high.mu


def test_dlc_reveal_distance_matches_ttc():
    s = catalog.load("dlc-ttc2.0")
    o = probe(s, "hold", duration_s=3.0)
    x_front = 27.78 * o.reveal_s + 2.254
    gap = s.obstacles[0].x_m - 0.7 - x_front
    assert gap == pytest.approx(2.0 * 27.78, abs=27.78 * 0.05 + 0.5)  # within one 20 Hz tick


def test_overrides_and_errors():
    s = catalog.load("dlc-ttc2.0").with_overrides(mu=0.6, ttc_s=1.5, speed_mps=20.0)
    assert (s.mu, s.reveal_ttc_s, s.speed_mps) == (0.6, 1.5, 20.0)
    with pytest.raises(ValueError, match="mu"):
        catalog.load("dlc-ttc2.0").with_overrides(mu=-1)
    with pytest.raises(ValueError, match="unknown scenario"):
        catalog.load("nope")
    with pytest.raises(ValueError, match="nope.toml: no such scenario file"):
        catalog.load("nope.toml")


def test_occlusion_and_geometry_helpers():
    wall = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    assert not line_of_sight(np.array([-5.0, 5.0]), np.array([15.0, 5.0]), [wall])
    assert line_of_sight(np.array([-5.0, -1.0]), np.array([15.0, -1.0]), [wall])
    d = point_polygon_distance(np.array([[5.0, 5.0], [13.0, 5.0], [13.0, 14.0]]), wall)
    np.testing.assert_allclose(d, [0.0, 3.0, 5.0])
    ob = Obstacle("o", 50.0, 0.0)
    per = Perception([ob], reveal="distance", reveal_distance_m=20.0)
    assert len(per.perceive(0.0, np.array([0.0, 0.0]), 0.0, 10.0)) == 0
    assert len(per.perceive(1.0, np.array([35.0, 0.0]), 0.0, 10.0)) == 1
    assert len(per.perceive(2.0, np.array([0.0, 0.0]), 0.0, 10.0)) == 1  # latched


def test_an_obstacle_inside_or_on_its_own_occluder_is_seen_and_still_hides_what_is_behind_it():
    truck = np.array([[40.0, -1.25], [50.0, -1.25], [50.0, 1.25], [40.0, 1.25]])
    eye = np.array([0.0, 0.0])
    for occluder in (truck, truck + [[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2], [-0.2, 0.2]]):  # same, larger
        box = Obstacle("truck", 45.0, 0.0, length_m=10.0, width_m=2.5)
        per = Perception([box], reveal="visible", occluders=[occluder])
        assert len(per.perceive(0.0, eye, 0.0, 15.0)) == 1  # its corners lie on / in its own body
        behind = Perception([Obstacle("walker", 60.0, 0.0)], reveal="visible", occluders=[occluder])
        assert len(behind.perceive(0.0, eye, 0.0, 15.0)) == 0  # the truck hides what is behind it
    building = np.array([[32.0, -6.99], [72.0, -6.99], [72.0, -40.0], [32.0, -40.0]])
    for walker in (Obstacle("inside", 50.0, -20.0, radius_m=0.3),
                   Obstacle("flush", 72.3, -20.0, radius_m=0.3)):
        per = Perception([walker], reveal="visible", occluders=[building])
        assert len(per.perceive(0.0, eye, 0.0, 15.0)) == 0  # a building is no walker's body


def test_a_long_box_is_perceived_as_circles_along_its_length():
    car = Obstacle("car", 10.0, 3.5, length_m=4.5, width_m=1.8, heading_rad=np.pi / 2, vx_mps=1.0, circles=3)
    rows = Perception([car], reveal="always").perceive(2.0, np.zeros(2), 0.0, 20.0)
    assert rows.shape == (3, 5)
    assert np.allclose(rows[:, 0], 12.0) and np.allclose(rows[:, 1], [2.0, 3.5, 5.0])  # along its heading
    assert np.allclose(rows[:, 2:4], [1.0, 0.0]) and np.allclose(rows[:, 4], np.hypot(0.75, 0.9))
    one = Perception([Obstacle("car", 10.0, 3.5, length_m=4.5, width_m=1.8)], reveal="always")
    assert one.perceive(0.0, np.zeros(2), 0.0, 20.0)[:, 4] == pytest.approx([np.hypot(2.25, 0.9)])


def test_the_circles_of_a_turning_car_move_with_its_yaw_rate():
    # a 4.5 m car turning at 0.5 rad/s while it drives at 10 m/s along x: its front circle moves left, its
    # rear circle right, by 0.5 rad/s x 1.5 m
    car = Obstacle("car", 0.0, 0.0, length_m=4.5, width_m=1.8, circles=3,
                   track=((0.0, 0.0, 0.0, 0.0), (2.0, 20.0, 0.0, 1.0)))
    v = car.circle_velocities(0.0)
    assert np.allclose(v, [[10.0, -0.75], [10.0, 0.0], [10.0, 0.75]])
    dt = 1e-4  # they are the circles' own motion
    assert np.allclose((car.circle_centres(dt) - car.circle_centres(0.0)) / dt, v, atol=1e-3)
    rows = Perception([car], reveal="always").perceive(0.0, np.zeros(2), 0.0, 20.0)
    assert np.allclose(rows[:, 2:4], v)


def test_a_perception_fault_hides_every_circle_of_an_obstacle():
    from scenarios.closed_loop import _faulty
    from scenarios.faults import Faults

    car = Obstacle("car", 60.0, 3.5, length_m=4.5, width_m=1.8, circles=3)
    seen = Perception([car, Obstacle("cone", 80.0, 0.0)], reveal="always")
    rows = seen.perceive(0.0, np.zeros(2), 0.0, 20.0)
    seen.seen_at_s["cone"] = -1.0  # seen a second ago: past the delay
    kept = _faulty(seen, rows, 0.0, Faults(reveal_delay_s=0.5), 0.05)  # one row per obstacle raised here
    assert len(rows) == 4 and np.allclose(kept, rows[3:])


def test_a_car_parked_in_the_next_lane_blocks_only_as_one_wide_circle():
    # its circumscribed circle (2.42 m) reaches y = 1.08 m, 0.67 m past the lane line (1.75 m) into the
    # ego's lane: the car stopped beside it; three circles (1.17 m each) leave the lane free
    import dataclasses
    from pathlib import Path

    from mmppi.settings import MPPISettings
    from scenarios.closed_loop import run_closed_loop

    three = catalog.load(str(Path(__file__).parents[1] / "examples" / "parked_beside.toml"))
    one = dataclasses.replace(three, obstacles=tuple(dataclasses.replace(o, circles=1)
                                                     for o in three.obstacles))
    speeds = {}
    for circles, scenario in ((1, one), (3, three)):
        res = run_closed_loop(scenario, "mmppi", samples=256, seed=0,
                              settings=MPPISettings(samples=256, n_obstacles=3))
        speeds[circles] = (res.summary["success"], float(np.min(res.trace["vx_mps"])))
    assert speeds[3][0] and speeds[3][1] > 15.0, speeds
    assert speeds[1][1] < 5.0, speeds
