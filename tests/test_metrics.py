"""Metrics on crafted states and traces; scenario-file and plant failures are reported, not raised."""

import dataclasses
import math

import numpy as np
import pytest

from model import ReferencePath, VehicleParams
from scenarios import catalog
from scenarios.closed_loop import run_closed_loop
from scenarios.metrics import (
    AWAY_SPEED_MPS,
    BLOCK_MARGIN_M,
    STOP_HOLD_S,
    StopDetector,
    clearance_m,
    first_obstacle_s,
    nearest_obstacle,
    off_road,
    path_blocked,
)
from scenarios.world import Obstacle

VEH = VehicleParams()


def test_clearance_and_collision_on_crafted_poses():
    box = Obstacle("box", 20.0, 0.0, length_m=2.0, width_m=2.0)
    reach = VEH.ego_circle_offsets_m[0] + VEH.ego_radius_m  # front circle's reach ahead of the CoG
    assert clearance_m(20.0 - 1.0 - reach - 0.5, 0.0, 0.0, 0.0, [box], VEH) == pytest.approx(0.5)
    assert clearance_m(20.0 - 1.0 - reach + 0.2, 0.0, 0.0, 0.0, [box], VEH) < 0  # overlap: collision
    long_box = Obstacle("long", 20.0, 0.0, length_m=6.0, width_m=2.0)
    beside = 1.0 + VEH.ego_radius_m + 0.3  # passing beside it (both circle centres over it), 0.3 m gap
    assert clearance_m(20.0, beside, 0.0, 0.0, [long_box], VEH) == pytest.approx(0.3)
    moving = Obstacle("m", 0.0, 10.0, vy_mps=-5.0, start_s=1.0)
    assert clearance_m(0.0, 0.0, 0.0, 0.5, [moving], VEH) > 7  # not yet moving
    assert clearance_m(0.0, 0.0, 0.0, 3.0, [moving], VEH) < 0  # arrived
    assert clearance_m(0.0, 0.0, 0.0, 0.0, [], VEH) == math.inf


def test_a_collision_names_the_obstacle_hit():
    from scenarios.runner import ending

    box, far = Obstacle("box", 20.0, 0.0, length_m=2.0, width_m=2.0), Obstacle("far", 60.0, 0.0)
    assert nearest_obstacle(19.0, 0.0, 0.0, 0.0, [far, box], VEH) == "box"
    assert nearest_obstacle(19.0, 0.0, 0.0, 0.0, [], VEH) == ""
    s = {"end": "collision", "collision": True, "events": {"collision_s": 2.07, "collision_with": "box"}}
    assert ending(s) == "collision with box at 2.1 s"
    s = {"end": "goal", "collision": True, "events": {"collision_s": 2.07, "collision_with": "box"}}
    assert ending(s) == "goal; collision with box at 2.1 s"


def test_off_road_uses_the_body_corners():
    path = ReferencePath.straight(left_edge_m=5.25, right_edge_m=-1.75)
    half_w = 0.805
    assert not off_road(50.0, -1.75 + half_w + 0.01, 0.0, path, 50.0)
    assert off_road(50.0, -1.75 + half_w - 0.01, 0.0, path, 50.0)
    assert off_road(50.0, 4.0, 0.5, path, 50.0)  # yawed: a corner pokes out on the left


def test_off_road_measures_each_corner_against_its_own_path_normal():
    # a tight left arc (R = 15 m): the car tangent to the path, its right side 0.05 m inside the right edge
    # by its own normal; the front-right corner lies 0.10 m beyond it by that corner's own normal, which
    # the CoG's normal (used until 2026-12-18) put 0.05 m inside
    path = ReferencePath.from_pieces([(40.0, 1.0 / 15.0)], left_edge_m=5.25, right_edge_m=-1.75)
    s_cog = 20.0
    x, y, psi = path.point(s_cog)
    d = -1.75 + 0.5 * VEH.body_width_m + 0.05
    xc, yc = x - math.sin(psi) * d, y + math.cos(psi) * d
    assert off_road(xc, yc, psi, path, s_cog, VEH)
    assert not off_road(xc, yc, psi, path, s_cog, VEH.replace(body_length_m=1.0))  # short car: inside


def test_stop_detector_holds_exactly_half_a_second_of_20_hz_samples():
    for start_ms in range(0, 2000, 7):  # plant time: a float sum of 1 ms steps
        t, det, confirmed = 0.0, StopDetector(), None
        for i in range(4000):
            if i % 50 == 0 and i >= start_ms and det.update(t, 0.0):
                confirmed = t - det.since_s
                break
            t += 1e-3
        assert confirmed == pytest.approx(STOP_HOLD_S, abs=1e-6)


def test_stop_detector_on_a_crafted_trace():
    det = StopDetector()
    t = np.arange(0, 3, 0.05)
    speed = np.where(t < 1.0, 5.0, np.where(t < 1.2, 0.05, np.where(t < 1.5, 0.3, 0.0)))
    stopped_at = next(ti for ti, v in zip(t, speed, strict=True) if det.update(ti, v))
    assert stopped_at == pytest.approx(1.5 + STOP_HOLD_S, abs=0.051)  # the short dip did not count


def test_stop_detector_clears_when_the_car_drives_off_again():
    det = StopDetector()
    assert [det.update(t, v) for t, v in ((0.0, 0.0), (0.6, 0.0), (0.7, 2.0), (0.8, 0.0))] == [
        False, True, False, False]  # driving off ends the stop; a new one needs the full hold again
    assert det.update(0.8 + STOP_HOLD_S, 0.0)


def test_path_blocked_only_by_an_obstacle_in_the_corridor_ahead():
    path = ReferencePath.straight(left_edge_m=5.25, right_edge_m=-1.75)
    box = Obstacle("B", 155.0, 3.5, length_m=1.4, width_m=1.4)  # the left lane, lateral extent 2.8-4.2 m

    def blocked(x, y, t=0.0, obstacles=(box,), goal=175.0):
        return path_blocked(x, y, 0.0, t, list(obstacles), path, x, goal, VEH)

    assert blocked(146.0, 3.5)  # in its lane, before it
    assert not blocked(146.0, 0.0)  # the other lane: the way ahead is clear
    edge = 2.8 - 0.5 * VEH.body_width_m - BLOCK_MARGIN_M  # ego centre offset where the margin just touches
    assert blocked(146.0, edge + 0.01) and not blocked(146.0, edge - 0.01)
    assert not blocked(160.0, 3.5)  # passed it
    beside = 4.2 + 0.5 * VEH.body_width_m  # body side on the box's left side's offset, 1.4 m long box
    assert blocked(155.0, beside + 0.3)  # beside it, 0.3 m gap (< the margin): counts
    assert not blocked(155.0, beside + BLOCK_MARGIN_M + 0.05)
    assert not blocked(146.0, 3.5, goal=150.0)  # beyond the goal
    assert not blocked(146.0, 3.5, obstacles=())
    crossing = Obstacle("c", 150.0, -6.0, vy_mps=4.0, start_s=0.0)  # crosses the lane around t = 1.5 s
    assert not blocked(140.0, 0.0, t=0.0, obstacles=(crossing,))
    assert blocked(140.0, 0.0, t=1.5, obstacles=(crossing,))


def test_path_blocked_ignores_a_lead_car_driving_away_and_a_yawed_body_s_spread():
    path = ReferencePath.straight(left_edge_m=5.25, right_edge_m=-1.75)
    lead = Obstacle("lead", 150.0, 0.0, length_m=4.5, width_m=1.8, vx_mps=AWAY_SPEED_MPS + 1.0)
    assert not path_blocked(0.0, 0.0, 0.0, 0.0, [lead], path, 0.0, 300.0, VEH)  # it drives off
    for angle_deg in (30.0, 45.0, 60.0, 90.0):  # a cyclist crossing at an angle, 6 m/s, in the lane now
        a = math.radians(angle_deg)
        cyclist = Obstacle("c", 150.0, 0.0, vx_mps=6.0 * math.cos(a), vy_mps=6.0 * math.sin(a))
        assert path_blocked(0.0, 0.0, 0.0, 0.0, [cyclist], path, 0.0, 300.0, VEH), angle_deg
    crawling = dataclasses.replace(lead, vx_mps=0.5 * AWAY_SPEED_MPS)
    assert path_blocked(0.0, 0.0, 0.0, 0.0, [crawling], path, 0.0, 300.0, VEH)
    oncoming = dataclasses.replace(lead, vx_mps=-10.0)
    assert path_blocked(0.0, 0.0, 0.0, 0.0, [oncoming], path, 0.0, 300.0, VEH)
    box = Obstacle("B", 155.0, 3.5, length_m=1.4, width_m=1.4)  # the left lane
    # at rest in the right lane, yawed 60 deg: its corners span both lanes, but the way along the path
    # is the right lane's
    assert not path_blocked(130.0, 0.0, math.radians(60.0), 0.0, [box], path, 130.0, 175.0, VEH)
    assert path_blocked(130.0, 3.5, math.radians(60.0), 0.0, [box], path, 130.0, 175.0, VEH)


def test_first_obstacle_is_the_first_ahead_of_the_ego_on_any_path():
    path = ReferencePath.from_pieces([(300.0, 0.0)], x0_m=500.0, y0_m=0.0, psi0_rad=math.pi / 2)
    ahead = Obstacle("A", 500.0, 100.0)
    behind = Obstacle("R", 500.0, -30.0)
    beyond = Obstacle("G", 500.0, 290.0)
    front_m = 0.5 * VEH.body_length_m
    assert first_obstacle_s(path, [ahead, behind, beyond], 250.0, front_m) == pytest.approx(100.0, abs=1e-6)
    assert first_obstacle_s(path, [behind], 250.0, front_m) == math.inf
    # no goal (inf) and a road that ends in an arc: searched over one turn, not evaluated at infinity
    curved = ReferencePath.from_pieces([(50.0, 0.0), (100.0, 0.01)])
    x, y, _ = curved.point(120.0)
    assert first_obstacle_s(curved, [Obstacle("A", float(x), float(y))], math.inf, front_m) == pytest.approx(
        120.0, abs=1e-6)


def test_bad_scenario_file_names_file_field_and_value(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nmu = -0.5\nspeed_mps = 10.0\n')
    with pytest.raises(ValueError, match=r"bad\.toml.*mu = -0\.5"):
        catalog.load(str(bad))
    bad.write_text('name = "x"\nmu = 0.5\n')
    with pytest.raises(ValueError, match="speed_mps: missing"):
        catalog.load(str(bad))
    bad.write_text('mu = 0.5\nspeed_mps = 10\n[[obstacles]]\nname = "o"\nx_m = 1\ny_m = 0\nlength_m = -1\n')
    with pytest.raises(ValueError, match="length_m"):
        catalog.load(str(bad))
    bad.write_text("mu = = 1")
    with pytest.raises(ValueError, match="not valid TOML"):
        catalog.load(str(bad))
    with pytest.raises(ValueError, match="dlc-ttc2.0"):  # an unknown name lists the known ones
        catalog.load("no-such-scenario")


class _FailingPlant:
    """Wraps the real plant and raises after a few hundred steps (a broken plant)."""

    def __init__(self, plant):
        self.plant, self.steps = plant, 0

    def __getattr__(self, name):
        return getattr(self.plant, name)

    def step(self, *args):
        self.steps += 1
        if self.steps > 300:
            raise RuntimeError("tyre model blew up")
        self.plant.step(*args)


def test_plant_failure_is_recorded_and_the_run_reports(monkeypatch):
    import scenarios.closed_loop as cl

    real = cl.make_plant
    monkeypatch.setattr(cl, "make_plant", lambda kind, scn, *a: _FailingPlant(real(kind, scn, *a)))
    res = run_closed_loop(catalog.load("curve"), "mppi", samples=64)
    s = res.summary
    assert s["end"] == "plant_failure" and not s["success"]
    assert "tyre model blew up" in s["events"]["plant_failure"]
