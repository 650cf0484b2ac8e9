"""Closed loop: every scenario runs headless end to end; MMPPI solves the reference DLC; outputs written."""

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
