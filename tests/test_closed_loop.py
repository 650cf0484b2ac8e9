"""Closed loop: every scenario runs headless end to end; MMPPI solves the reference DLC; outputs written."""

import dataclasses
import json

import numpy as np
import pytest

from scenarios import catalog
from scenarios.closed_loop import TRACE_FIELDS, run_closed_loop
from scenarios.runner import results_table, write_run

SUMMARY_KEYS = {"scenario", "controller", "backend", "seed", "samples", "horizon", "mu", "ttc_s", "success",
                "collision", "off_road", "min_clearance_m", "max_abs_sideslip_deg", "max_abs_yaw_rate_radps",
                "max_lateral_accel_mps2", "final_speed_mps", "stopped", "sim_time_s", "solve_ms",
                "modes_selected", "version"}


@pytest.mark.parametrize("name", catalog.available())
def test_every_scenario_runs_headless(name, tmp_path):
    scenario = catalog.load(name)
    res = run_closed_loop(scenario, "mmppi", samples=256, seed=1)
    s = res.summary
    assert SUMMARY_KEYS <= set(s)
    assert s["sim_time_s"] > 0.5 and np.isfinite(s["max_abs_sideslip_deg"])
    assert set(res.trace) == set(TRACE_FIELDS) and all(np.all(np.isfinite(res.trace[k]))
                                                       for k in ("x_m", "y_m", "vx_mps"))
    write_run(res, scenario, tmp_path / name, figures=name == "dlc-ttc2.0")
    loaded = json.loads((tmp_path / name / "summary.json").read_text())
    assert loaded["scenario"] == name
    assert "| " + name in results_table([s])


def test_mmppi_stops_before_the_obstacle_on_low_friction():
    # the paper's low-friction behaviour; measured: a stop before A, clearance >= 2.7 m, in 20 of 20 seeds
    s = run_closed_loop(catalog.load("dlc-low-mu"), "mmppi", samples=2600, seed=0).summary
    assert s["success"] and s["stopped_before_first_obstacle"] and not s["collision"], s
    assert s["min_clearance_m"] > 0.5 and s["mode_share_max"]["brake"] > 0.5


def test_mmppi_brakes_first_then_evades_on_the_double_lane_change():
    # the paper's dlc behaviour, with the default actuation (the plan one actuator lag ahead; with
    # "integrate" this run leaves the road, RESULTS.md). After A the car returns to the right lane and drives
    # on past B (in the other lane) to the goal; with the modes' cost variants during the whole encounter
    # (mode_relief = "always", the earlier rule) it stood still there with the way clear
    s = run_closed_loop(catalog.load("dlc-ttc2.0"), "mmppi", samples=2600, seed=0).summary
    assert s["actuation"] == "lead"
    assert not s["collision"] and not s["off_road"] and not s["stopped_before_first_obstacle"], s
    assert s["mode_share_max"]["brake"] >= 0.05 and s["mode_share_max"]["evasive"] >= 0.05
    assert s["speed_at_first_obstacle_mps"] < 0.85 * s["initial_speed_mps"], s
    assert s["end"] == "goal" and s["stopped_clear_s"] is None and s["success"], s
    assert 0 < s["mode_relief_steps"] < s["modes_active_steps"], s


def test_mode_relief_always_stops_needlessly_before_the_second_obstacle():
    from mmppi.settings import MPPISettings

    settings = MPPISettings(seed=0, mode_relief="always")
    s = run_closed_loop(catalog.load("dlc-ttc2.0"), "mmppi", seed=0, settings=settings).summary
    assert s["end"] == "timeout" and s["stopped_clear_s"] is not None and not s["success"], s


def test_mmppi_accelerates_past_the_occluded_cyclists():
    # the paper's occlusion behaviour; measured: passes at ~78 km/h (from 70 km/h) in 20 of 20 seeds. The
    # accel mode's largest share in a run varies with the seed: 0.46-0.73 over seeds 0-5 (0.30-0.74 before
    # the weights were accumulated in double precision), so only "a substantial share" is pinned
    s = run_closed_loop(catalog.load("occlusion"), "mmppi", samples=2600, seed=0).summary
    assert s["success"] and s["speed_at_first_obstacle_mps"] > s["initial_speed_mps"], s
    assert s["mode_share_max"]["accel"] > 0.25


def test_same_seed_same_run():
    scenario = catalog.load("curve").with_overrides(speed_mps=15.0)
    a = run_closed_loop(scenario, "mppi", samples=128, seed=3)
    b = run_closed_loop(scenario, "mppi", samples=128, seed=3)
    np.testing.assert_array_equal(a.trace["x_m"], b.trace["x_m"])


class _StopThenDriveOn:
    """Brakes to a standstill, stands still for about a second with the way clear, then drives on."""

    name = "stop-then-drive-on"

    def __init__(self):
        from types import SimpleNamespace

        self.settings, self.t_s = SimpleNamespace(dt_s=0.05, horizon=2), -0.05

    def step(self, x, obstacles=()):
        from mmppi.plan import Plan
        from model.vehicle import NX, State

        self.t_s += 0.05
        accel_mps2 = -4.0 if self.t_s < 3.0 else 2.0
        u = np.array([0.0, np.clip(20.0 * (accel_mps2 - x[State.AX]), -25.0, 25.0)])
        x_plan = np.zeros((3, NX))
        return Plan(u_applied=u, u_plan=np.tile(u, (2, 1)), x_plan=x_plan, cost=0.0, modes=(),
                    selected="prior", rollouts=np.zeros((0, 3, NX)), rollout_modes=np.zeros(0, int))


def test_a_car_that_drove_off_after_a_clear_way_stop_is_not_stopped_when_the_way_closes():
    # a stop used to latch: after any standstill, the first period with an obstacle in the way ended the run
    # as "stopped" (a success) while the car drove at 6 m/s (seen once, kstudy K = 128, an off-road run)
    from model import ReferencePath
    from scenarios.world import Obstacle

    path = ReferencePath.straight(left_edge_m=5.25, right_edge_m=-1.75)
    crossing = Obstacle("c", 90.0, -8.0, vy_mps=3.0, start_s=6.0)  # enters the lane ~8 s, far ahead
    scenario = catalog.Scenario("latch", "", mu=1.0, speed_mps=8.0, duration_s=10.0, goal_s_m=200.0,
                                path=path, obstacles=(crossing,), reveal="distance", reveal_distance_m=1.0)
    s = run_closed_loop(scenario, _StopThenDriveOn(), actuation="integrate").summary
    assert s["stopped_clear_s"] is not None and s["final_speed_mps"] > 1.0, s
    assert s["end"] == "timeout" and not s["stopped"] and not s["success"], s


@pytest.mark.parametrize("name", ["dlc-ttc2.0", "occlusion"])
def test_a_controller_that_only_ever_falls_back_never_succeeds(name, monkeypatch):
    # every step fails, so the braking fallback stops the car long before anything is seen (occlusion: the
    # cyclists come into view of the stopped car and cross in front of it); that stop avoids nothing
    # (until 2026-12-18 these runs were successes, "stopped before the first obstacle")
    from mmppi.controller import MultiModalMPPI

    def fail(self, *args, **kwargs):
        raise RuntimeError("evaluator broken")

    monkeypatch.setattr(MultiModalMPPI, "_step", fail)
    with pytest.warns(UserWarning, match="braking fallback"):
        s = run_closed_loop(catalog.load(name), "mmppi", samples=64).summary
    assert s["fallback_steps"] > 0 and not s["success"] and s["end"] == "timeout", s
    assert not s["stopped_before_first_obstacle"]


def _crossing_scenario(*obstacles):
    from model import ReferencePath

    path = ReferencePath.straight(left_edge_m=5.25, right_edge_m=-1.75)
    return catalog.Scenario("rest", "", mu=1.0, speed_mps=8.0, duration_s=5.0, goal_s_m=200.0, path=path,
                            obstacles=obstacles, reveal="distance", reveal_distance_m=31.0)


def test_an_obstacle_seen_while_the_car_stands_keeps_a_justified_stop():
    # the car brakes for cyclist A (seen at t = 0) and comes to rest at 1.2 s while A is in its lane; A has
    # left the lane when the stop is confirmed (1.7 s), but B, seen only at 1.3 s, is in it by then
    from test_own_objects import BrakeWhenSeen

    from scenarios.world import Obstacle

    a = Obstacle("A", 30.0, -3.0, vy_mps=3.0, length_m=0.6, width_m=0.6)
    b = Obstacle("B", 36.5, 7.7, vy_mps=-4.0, length_m=0.6, width_m=0.6)
    s = run_closed_loop(_crossing_scenario(a, b), BrakeWhenSeen()).summary
    assert s["end"] == "stopped" and s["success"] and s["stopped_clear_s"] is None, s
    alone = run_closed_loop(_crossing_scenario(a), BrakeWhenSeen()).summary  # nobody in the way at 1.7 s
    assert alone["end"] == "timeout" and not alone["success"] and alone["stopped_clear_s"] is not None


def test_a_stop_in_the_way_of_an_oncoming_obstacle_does_not_end_the_run():
    # stopped before A in its lane, with B coming down the same lane at 5 m/s: no safe state; the run goes
    # on (here to the time-out before B arrives), where it used to end as a successful stop
    from test_own_objects import BrakeWhenSeen

    from scenarios.world import Obstacle

    a = Obstacle("A", 30.0, 0.0)
    b = Obstacle("B", 43.0, 0.0, vx_mps=-5.0)
    s = run_closed_loop(_crossing_scenario(a, b), BrakeWhenSeen()).summary
    assert s["end"] == "timeout" and not s["success"], s
    s = run_closed_loop(_crossing_scenario(a, dataclasses.replace(b, vx_mps=5.0)), BrakeWhenSeen()).summary
    assert s["end"] == "stopped" and s["success"], s  # B driving away: A alone blocks, the stop holds


def test_a_stop_that_a_road_user_from_behind_runs_into_is_no_safe_stop():
    # stopped before A, a car following in the lane at 6 m/s that never brakes: the stop ended the run as a
    # success; now the standing car is checked against every road user's true motion up to the scenario's
    # end, so the run goes on and the follower hits it
    from test_own_objects import BrakeWhenSeen

    from scenarios.world import Obstacle

    a = Obstacle("A", 30.0, 0.0)
    follower = Obstacle("F", -20.0, 0.0, length_m=4.5, width_m=1.8, vx_mps=6.0)
    s = run_closed_loop(_crossing_scenario(a, follower), BrakeWhenSeen()).summary
    assert s["end"] == "collision" and not s["success"] and s["final_speed_mps"] < 0.1, s
    slow = dataclasses.replace(follower, vx_mps=1.0)  # reaches the car's rear after the scenario's end
    s = run_closed_loop(_crossing_scenario(a, slow), BrakeWhenSeen()).summary
    assert s["end"] == "stopped" and s["success"], s


def test_a_stop_made_by_the_braking_fallback_is_no_success(monkeypatch):
    # every step fails and the fallback brakes; obstacle A is perceived at t = 0, so the standstill that
    # follows is "before an obstacle in the way": it used to count as a safe stop, a success
    from mmppi.controller import MPPI
    from scenarios.world import Obstacle

    def fail(self, *args, **kwargs):
        raise RuntimeError("evaluator broken")

    monkeypatch.setattr(MPPI, "_step", fail)
    with pytest.warns(UserWarning, match="braking fallback"):
        s = run_closed_loop(_crossing_scenario(Obstacle("A", 30.0, 0.0)), "mppi", samples=64).summary
    assert s["end"] == "stopped" and not s["success"] and s["fallback_steps"] > 0, s
    assert "fallback step" in s["controller_failure"]


def test_a_run_in_which_no_plan_was_applied_is_no_success():
    from scenarios.closed_loop import controller_failure

    assert controller_failure("goal", 0, 40, 40, latency=True).startswith("no plan was applied")
    assert controller_failure("goal", 0, 39, 40, latency=True) is None
    # 51 of 52 plans dropped, the car on its first plan past that plan's horizon: was a success
    assert "in a row" in controller_failure("goal", 0, 51, 52, True, longest_dropped_run=51, horizon_steps=50)
    assert controller_failure("goal", 0, 30, 52, True, longest_dropped_run=10, horizon_steps=50) is None
    assert controller_failure("goal", 3, 0, 40, latency=False) is None  # the fallback on the way: its own net
    assert controller_failure("stopped", 0, 0, 40, latency=False) is None


def test_a_latency_run_on_one_plan_longer_than_its_horizon_is_no_success():
    # the first solve is quick, every later one takes a second: with --latency only the first plan is ever
    # applied, and the car coasted to the goal on it (a success, 51 of 52 plans dropped)
    from test_own_objects import BrakeWhenSeen

    from model import ReferencePath

    class SlowAfterFirst(BrakeWhenSeen):
        calls, slow_ms = 0, 1000.0

        def step(self, x, obstacles=()):
            plan = super().step(x, obstacles)
            self.calls += 1
            return dataclasses.replace(plan, timings_ms={"total": 1.0 if self.calls == 1 else self.slow_ms})

    class Quick(SlowAfterFirst):
        slow_ms = 1.0

    path = ReferencePath.straight(left_edge_m=1.75, right_edge_m=-1.75)
    scenario = catalog.Scenario("coast", "", mu=1.0, speed_mps=10.0, duration_s=8.0, goal_s_m=60.0,
                                path=path, obstacles=(), reveal="always")
    s = run_closed_loop(scenario, SlowAfterFirst(), latency=True).summary
    assert s["end"] == "goal" and not s["success"] and s["dropped_plans"] > 50, s
    assert "in a row" in s["controller_failure"]
    s = run_closed_loop(scenario, Quick(), latency=True).summary
    assert s["success"] and s["dropped_plans"] == 0
