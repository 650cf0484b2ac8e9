"""NLP MPC baseline: the NLP solution against the batched evaluator, the optimality gap of MMPPI against it,
the fallback on bad input, quiet solver output, and one closed-loop run."""

import json
import math

import numpy as np
import pytest

import codegen
from mmppi.controller import MultiModalMPPI
from mmppi.evaluator import rollout_evaluator
from mmppi.nlp import NLPController, NLPSettings, prefer_iterate
from mmppi.settings import MPPISettings
from model import build_step
from model.vehicle import NU, NX, Input, State

T = 50
U_LO, U_HI = np.array([-1.0, -25.0]), np.array([1.0, 25.0])


@pytest.fixture(scope="module")
def smooth_ev():
    """Batched c / float64 rollouts of the *smooth* step (the NLP's cost)."""
    return codegen.compile_rollout(build_step(smooth=True).fn, T, backend="c", dtype="float64")


@pytest.fixture(scope="module")
def ctl():
    # these tests check the solution, not the speed: no wall-time limit (a loaded CI machine hit 1 s); the
    # monotone barrier converges tighter here (final constraint violation ~1e-14 against 1e-8 with adaptive),
    # which the 1e-9 trajectory checks below need
    return NLPController(NLPSettings(max_wall_time_s=math.inf, mu_strategy="monotone"), v_ref_mps=20.0)


def rollout(ev, x0, U, p):
    res = ev(x0, U[None], np.zeros((T, NU, 1)), np.zeros(1, np.int32), p[None], U_LO, U_HI, want_traj=True)
    return float(res.cost[0]), res.traj[:, :, 0]


def free_road_state():
    x = np.zeros(NX)
    x[State.VX], x[State.Y] = 15.0, 1.0  # 1 m off the lane centre, 5 m/s below the reference speed
    return x


def obstacle_problem():
    x = np.zeros(NX)
    x[State.VX] = 20.0
    return x, np.array([[40.0, -0.2, 0.0, 0.0, 0.7]])  # 2 s ahead, slightly right of the lane centre


PROBLEMS = {"free_road": (free_road_state(), np.zeros((0, 5))), "obstacle": obstacle_problem()}


def test_settings_are_validated():
    for bad in (dict(solver="snopt"), dict(max_iter=0), dict(max_wall_time_s=0.0), dict(tol=-1.0),
                dict(print_level=13), dict(warm_start="yes"), dict(max_cpu_time_s=float("nan")),
                dict(unconverged="iterate")):
        name = next(iter(bad))
        with pytest.raises(ValueError, match=f"NLPSettings.{name}"):
            NLPSettings(**bad)
    assert NLPSettings().iterations == 200 and NLPSettings(max_iter=7).iterations == 7


@pytest.mark.parametrize("name", PROBLEMS)
def test_solution_matches_the_batched_evaluator(ctl, smooth_ev, name):
    x0, obs = PROBLEMS[name]
    ctl.reset()
    plan = ctl.step(x0, obs, shift=False)
    assert not plan.fallback and plan.status in ("Solve_Succeeded", "Solved_To_Acceptable_Level"), plan.status
    assert plan.x_plan.shape == (T + 1, NX) and plan.u_plan.shape == (T, NU)
    assert plan.rollouts.shape == (0, T + 1, NX) and plan.rollout_modes.shape == (0,)
    assert [m.name for m in plan.modes] == ["nlp"] and {"total", "solve"} <= set(plan.timings_ms)
    assert np.all(plan.u_plan >= U_LO - 1e-9) and np.all(plan.u_plan <= U_HI + 1e-9)
    p, _ = ctl.task.params(x0, obs)
    # dynamics: the non-smooth (generated) kernel has the same dynamics
    res = rollout_evaluator("c", "float64", T)(x0, plan.u_plan[None], np.zeros((T, NU, 1)),
                                                np.zeros(1, np.int32), p[None], U_LO, U_HI, want_traj=True)
    err_x = np.abs(res.traj[:, :, 0] - plan.x_plan).max()
    cost, traj = rollout(smooth_ev, x0, plan.u_plan, p)
    rel = abs(cost - plan.cost) / abs(plan.cost)
    print(f"{name}: max |X_ev - X*| = {err_x:.2e}, smooth cost rel. error = {rel:.2e}")
    # measured: 1e-14 (free road) and 6e-11 (obstacle) in X, 1e-15 / 1e-12 relative in the cost; the
    # residual is IPOPT's final constraint violation propagated along the horizon
    assert err_x < 1e-9 and np.abs(traj - plan.x_plan).max() < 1e-9
    assert rel < 1e-9


@pytest.mark.parametrize("name", PROBLEMS)
def test_open_loop_optimality_gap_of_mmppi(ctl, smooth_ev, name):
    x0, obs = PROBLEMS[name]
    ctl.reset()
    nlp_cost = ctl.step(x0, obs, shift=False).cost
    p, _ = ctl.task.params(x0, obs)
    mmppi = MultiModalMPPI(MPPISettings(samples=2600, seed=0), v_ref_mps=20.0)
    for _ in range(5):
        plan = mmppi.step(x0, obs, shift=False)
    mmppi_cost, _ = rollout(smooth_ev, x0, plan.u_plan, p)  # MMPPI's plan under the NLP's smooth cost
    gap = (mmppi_cost - nlp_cost) / nlp_cost
    print(f"{name}: NLP {nlp_cost:.2f}, MMPPI (5 iterations, K = 2600) {mmppi_cost:.2f} "
          f"(its own non-smooth cost {plan.cost:.2f}), gap {100 * gap:.1f} %")
    # measured (seeds 0-2, 5 iterations): free road 27-41 %, obstacle 16-21 %; the NLP is never worse
    assert nlp_cost <= mmppi_cost * 1.001
    assert gap < 1.5


def test_failed_solve_falls_back_to_the_previous_plan_shifted():
    x0, obs = obstacle_problem()
    c = NLPController(NLPSettings(max_iter=1, unconverged="fallback"), v_ref_mps=20.0)
    first = c.step(x0, obs)
    assert first.fallback and first.status == "Maximum_Iterations_Exceeded"
    # no previous plan: maximum braking, steering held
    assert np.all(first.u_plan[:, Input.DELTA_RATE] == 0) and first.u_plan[0, Input.JERK] < 0
    second = c.step(x0, obs)
    assert second.fallback and second.selected == "fallback"
    np.testing.assert_array_equal(second.u_plan[:-1], first.u_plan[1:])
    assert np.all(np.isfinite(second.x_plan))


def test_prefer_iterate_ranks_overlap_first_then_cost():
    assert prefer_iterate(True, 10.0, True, 20.0) and not prefer_iterate(True, 20.0, True, 10.0)
    assert not prefer_iterate(True, 10.0, True, 10.0)  # a tie keeps the fallback
    assert prefer_iterate(True, 1e9, False, 1.0)  # overlap-free beats cheaper but overlapping
    assert not prefer_iterate(False, 1.0, True, 1e9)
    assert prefer_iterate(False, 1.0, False, 2.0)  # both overlap: the cheaper
    assert prefer_iterate(True, 5.0, True, math.nan) and not prefer_iterate(True, math.inf, True, 5.0)


def test_min_overlap_margin_finds_an_overlap(ctl):
    x0, obs = obstacle_problem()
    p, _ = ctl.task.params(x0, obs)
    straight, _ = ctl.problem.roll(x0, np.zeros((T, NU)), p)  # on at 20 m/s through the obstacle at 40 m
    assert ctl.problem.min_overlap_margin(straight, p) < 0
    p_free, _ = ctl.task.params(x0, np.zeros((0, 5)))
    assert ctl.problem.min_overlap_margin(straight, p_free) > 1e5  # inactive slots never overlap


@pytest.mark.parametrize("unconverged", ["best", "fallback"])
def test_solve_stopped_at_its_limit_applies_the_better_of_iterate_and_fallback(unconverged):
    x0, obs = obstacle_problem()
    c = NLPController(NLPSettings(max_iter=3, unconverged=unconverged), v_ref_mps=20.0)
    first = c.step(x0, obs)  # cold: the iterate after 3 iterations is worse than braking (measured)
    assert first.fallback and first.converged
    x1 = first.x_plan[1].copy()
    p, _ = c.task.params(x1, obs)
    if unconverged == "best":
        # the next solve goes on from that iterate and its multipliers, not from the braking plan
        assert "its last iterate was the worse plan" in first.status
        resumed_u = c._resume[1]
        w0, duals = c._guess(x1, p, shift=True)
        np.testing.assert_array_equal(c.problem.unpack(w0)[1][:-1], resumed_u[1:])
        assert set(duals) == {"lam_g0", "lam_x0"} and c._resume is None
    c.reset(u_init=np.concatenate([first.u_plan[1:], first.u_plan[-1:]]))  # start from braking, shifted
    assert c._resume is None
    _, fallback_cost = c.problem.roll(x1, c.u_last, p)
    second = c.step(x1, obs, shift=False)
    assert second.status.startswith("Maximum_Iterations_Exceeded")
    if unconverged == "fallback":
        assert second.fallback and second.converged
        return
    # the iterate is applied: not a fallback, flagged unconverged, its plan the rollout of its inputs
    assert not second.fallback and not second.converged and "last iterate applied" in second.status
    X, cost = c.problem.roll(x1, second.u_plan, p)
    np.testing.assert_allclose(second.x_plan, X, atol=1e-12)
    assert second.cost == pytest.approx(cost, rel=1e-12)
    assert cost < fallback_cost and c.problem.min_overlap_margin(X, p) >= 0
    assert c.solved_last  # the next solve goes on from the iterate and its multipliers


def test_non_finite_state_falls_back_without_raising(ctl):
    ctl.reset()
    x = free_road_state()
    good = ctl.step(x)
    bad = x.copy()
    bad[State.VX] = np.nan
    plan = ctl.step(bad)
    assert plan.fallback and plan.status == "non-finite state"
    np.testing.assert_array_equal(plan.u_plan[:-1], good.u_plan[1:])
    assert not ctl.step(x).fallback  # recovers on the next good state


def test_ipopt_is_quiet_by_default(capfd):
    x0, obs = obstacle_problem()
    c = NLPController(v_ref_mps=20.0)
    capfd.readouterr()
    c.step(x0, obs)
    c.step(x0, obs)
    out, err = capfd.readouterr()
    assert out.strip() == "", out[:500]


def test_warm_start_cuts_iterations(ctl):
    x0, obs = obstacle_problem()
    ctl.reset()
    cold = ctl.step(x0, obs, shift=False)
    warm = ctl.step(x0, obs, shift=False)
    assert warm.timings_ms["iterations"] < cold.timings_ms["iterations"]
    assert warm.cost == pytest.approx(cold.cost, rel=1e-6)


def test_closed_loop_double_lane_change(tmp_path):
    # measured (2 cores): success, min clearance 1.34 m, solve mean ~47 ms, p99 ~480 ms, 2 fallbacks; ~8 s
    from scenarios import catalog
    from scenarios.closed_loop import run_closed_loop
    from scenarios.runner import write_run

    scenario = catalog.load("dlc-ttc2.0")
    res = run_closed_loop(scenario, "nlp", seed=0)
    s = res.summary
    print({k: s[k] for k in ("success", "end", "min_clearance_m", "solve_ms", "modes_selected")})
    write_run(res, scenario, tmp_path, figures=False)
    assert json.loads((tmp_path / "summary.json").read_text())["controller"] == "nlp"
    assert s["sim_time_s"] > 0.5 and s["horizon"] == T
    assert s["unconverged_steps"] == int(res.trace["unconverged"].sum()) <= len(res.trace["t_s"])


def test_result_line_names_fallback_and_unconverged_steps():
    from scenarios.runner import _one_line

    s = {"success": True, "valid": True, "end": "goal", "min_clearance_m": 1.0, "max_abs_sideslip_deg": 2.0,
         "final_speed_mps": 20.0, "solve_ms": {"mean": 12.0, "p99": 45.0, "max": 47.0}, "wall_time_s": 3.0,
         "fallback_steps": 0, "unconverged_steps": 0}
    assert "max 47.00 ms" in _one_line(s) and "unconverged" not in _one_line(s)
    line = _one_line({**s, "fallback_steps": 1, "unconverged_steps": 4})
    assert "fallback steps 1, unconverged steps 4" in line


def test_result_line_says_which_controller_and_why_a_run_that_ended_failed():
    from scenarios.runner import _one_line

    s = {"controller": "mmppi", "success": False, "valid": True, "end": "goal", "off_road": True,
         "min_clearance_m": 1.0, "max_abs_sideslip_deg": 2.0, "final_speed_mps": 20.0,
         "solve_ms": {"mean": 12.0, "p99": 45.0, "max": 47.0}, "wall_time_s": 3.0,
         "events": {"off_road_s": 3.25}, "stopped_clear_s": None}
    assert "-> mmppi: FAIL (goal; off road at 3.2 s)" in _one_line(s)
    late = {**s, "end": "timeout", "off_road": False, "stopped_clear_s": 5.5}
    assert "FAIL (timeout; stood still with the way clear at 5.5 s)" in _one_line(late)
    hit = {**s, "end": "collision", "off_road": False, "collision": True, "events": {"collision_s": 2.1}}
    assert "FAIL (collision at 2.1 s)" in _one_line(hit)


def test_the_plans_arrays_are_the_callers_and_critical_obstacle_indexes_their_rows():
    ctl = NLPController(NLPSettings(max_wall_time_s=math.inf), v_ref_mps=20.0)
    x = np.zeros(NX)
    x[State.VX] = 20.0
    obstacles = [[np.nan, 0.0, 0.0, 0.0, 1.0], [40.0, -0.2, 0.0, 0.0, 0.7]]  # row 0 is dropped
    with pytest.warns(UserWarning, match="dropping 1 perceived obstacle"):
        plan = ctl.step(x, obstacles)
    assert plan.critical_obstacle == 1
    kept = ctl.u_last.copy()
    plan.u_plan[:] = 0.0  # the caller edits its plan: not the next warm start
    np.testing.assert_array_equal(ctl.u_last, kept)
    with pytest.raises(ValueError, match="v_ref_mps .* finite speed >= 0"):
        ctl.step(x, obstacles, v_ref_mps=-1.0)
