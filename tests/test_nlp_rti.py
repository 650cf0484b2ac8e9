"""SQP real-time iteration: its QP model against the true cost, convergence to IPOPT's optimum when iterated,
its fallback, the CLI's --nlp-solver / --nlp-settings, and the per-step optimality check."""

import math

import numpy as np
import pytest

from mmppi.nlp import NLPController, NLPSettings
from model.vehicle import NU, NX, State
from scenarios.cli import main

T = 50


def obstacle_problem():
    x = np.zeros(NX)
    x[State.VX] = 20.0
    return x, np.array([[40.0, -0.2, 0.0, 0.0, 0.7]])


@pytest.fixture(scope="module")
def rti():
    return NLPController(NLPSettings(solver="sqp-rti"), v_ref_mps=20.0)


def test_qp_gradient_is_the_cost_gradient(rti, monkeypatch):
    """The condensed QP's linear term is the gradient of the rollout cost w.r.t. the inputs."""
    x, obs = obstacle_problem()
    solver, tr = rti.solver, rti.problem
    p, _ = rti.task.params(x, obs)
    U = np.random.default_rng(1).normal(size=(T, NU)) * [0.05, 1.0]
    X, c0 = tr.roll(x, U, p)
    captured = {}
    solve_qp = solver.solve_qp

    def spy(H, g, A, lo, hi):
        captured.update(H=H, g=g)
        return solve_qp(H, g, A, lo, hi)

    monkeypatch.setattr(solver, "solve_qp", spy)
    solver(x0=tr.pack(X, U), p=np.r_[x, p], lbx=rti.lbw, ubx=rti.ubw, lbg=tr.lbg, ubg=tr.ubg)
    g = captured["g"][:T * NU]
    d = np.random.default_rng(2).normal(size=T * NU) * np.tile([1e-6, 1e-5], T)
    _, c1 = tr.roll(x, U + d.reshape(T, NU), p)
    _, c2 = tr.roll(x, U - d.reshape(T, NU), p)
    assert abs((c1 - c2) / 2 - g @ d) < 1e-3 * abs(g @ d)


def test_iterated_rti_converges_to_the_ipopt_optimum(rti):
    x, obs = obstacle_problem()
    ref = NLPController(NLPSettings(max_wall_time_s=math.inf), v_ref_mps=20.0).step(x, obs, shift=False)
    rti.reset()
    costs = []
    for _ in range(25):
        plan = rti.step(x, obs, shift=False)
        assert not plan.fallback, plan.status
        costs.append(plan.cost)
    assert {"preparation", "feedback", "total"} <= set(plan.timings_ms)
    print(f"RTI costs {costs[0]:.1f} -> {costs[-1]:.4f}, IPOPT {ref.cost:.4f}")
    assert all(b <= a + 1e-9 for a, b in zip(costs, costs[1:], strict=False))  # the line search never climbs
    assert abs(costs[-1] - ref.cost) < 1e-3 * ref.cost
    assert np.all(plan.u_plan >= rti.u_lo - 1e-12) and np.all(plan.u_plan <= rti.u_hi + 1e-12)


def test_failed_qp_falls_back_to_the_shifted_plan(rti, monkeypatch):
    x, obs = obstacle_problem()
    rti.reset()
    first = rti.step(x, obs)
    solve_qp = rti.solver.solve_qp

    def failing(*args):  # a QP solver that reports an infeasible problem
        v, _, _, it = solve_qp(*args)
        return v, False, "DAQP exit flag -1", it

    monkeypatch.setattr(rti.solver, "solve_qp", failing)
    plan = rti.step(first.x_plan[1], obs)
    assert plan.fallback and plan.status == "QP failed: DAQP exit flag -1", plan.status
    assert np.allclose(plan.u_plan[:-1], first.u_plan[1:])


def test_rti_without_a_compiler_matches_the_compiled_one():
    """derivatives="casadi": the same iteration evaluated by CasADi (no compiler), the same plan."""
    x, obs = obstacle_problem()
    plans = [NLPController(NLPSettings(solver="sqp-rti", derivatives=d), v_ref_mps=20.0).step(x, obs)
             for d in ("generated", "casadi")]
    assert not plans[0].fallback and not plans[1].fallback
    assert abs(plans[0].cost - plans[1].cost) < 1e-6 * abs(plans[1].cost)
    assert np.abs(plans[0].u_plan - plans[1].u_plan).max() < 1e-6


def test_rti_settings_are_checked():
    with pytest.raises(ValueError, match="NLPSettings.max_iter"):
        NLPSettings(solver="sqp-rti", max_iter=3)
    with pytest.raises(ValueError, match="NLPSettings.rti_slack_weight"):
        NLPSettings(solver="sqp-rti", rti_slack_weight=-1.0)


def test_cli_nlp_settings_file_and_solver(tmp_path, capsys):
    good = tmp_path / "nlp.toml"
    good.write_text("[nlp]\nsolver = \"ipopt\"\nrti_slack_weight = 1e3\n")
    out = tmp_path / "run"
    rc = main(["run", "dlc-low-mu", "--controller", "nlp", "--nlp-settings", str(good), "--nlp-solver",
               "sqp-rti", "--setting", "tcpa_threshold_s=1.5", "--out", str(out)])
    assert rc == 0
    import json

    summary = json.loads((out / "summary.json").read_text())
    assert summary["nlp_solver"] == "sqp-rti" and summary["nlp_derivatives"] == "generated"
    # what ran off the defaults, from the file, --nlp-solver and a shared --setting alike
    assert summary["nlp_settings"] == {"solver": "sqp-rti", "rti_slack_weight": 1e3, "tcpa_threshold_s": 1.5}
    bad = tmp_path / "bad.toml"
    bad.write_text('[nlp]\nmax_iter = 0\n')
    capsys.readouterr()  # the good run's progress (stderr) is not part of the error
    assert main(["run", "dlc-low-mu", "--controller", "nlp", "--nlp-settings", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "NLPSettings.max_iter" in err and err.count("\n") == 1
    typo = tmp_path / "typo.toml"
    typo.write_text('[nlp]\nmax_iters = 10\n')
    assert main(["run", "dlc-low-mu", "--controller", "nlp", "--nlp-settings", str(typo)]) == 2
    assert "max_iters" in capsys.readouterr().err


def test_optimality_check_scores_plans_against_the_nlp():
    from scenarios.optimality import OptimalityCheck

    x, obs = obstacle_problem()
    check = OptimalityCheck(v_ref_mps=20.0)
    U = np.zeros((T, NU))
    check.check(x, obs, U)  # straight on at speed into the obstacle: far from optimal
    check.check(np.full(NX, np.nan), obs, U)  # a bad state is recorded as not checked
    s, a = check.summary(), check.arrays()
    assert s["steps"] == 2 and s["solved"] == 1
    assert a["plan_cost_smooth"][0] > a["nlp_optimum"][0] > 0 and s["gap_median"] > 1.0
    assert math.isnan(a["nlp_optimum"][1])


def test_nlp_bench_reports_every_variant():
    from mmppi.bench import NLP_VARIANTS, nlp_bench

    rows = nlp_bench(repeats=1)
    assert [r["name"] for r in rows] == [f"{n}-{p}" for n, _ in NLP_VARIANTS for p in ("cold", "warm")]
    for r in rows:
        assert r["median_ms"] > 0 and r["iterations"] >= 1 and r["ms_per_iteration"] > 0, r
    assert all("function_evaluations_ms" in r for r in rows if "ipopt" in r["name"])


def _revealed_ahead(ctl, y_obstacle_m):
    """Twenty steps of free driving at 20 m/s on the controller's own prediction, then an obstacle 30 m
    ahead, `y_obstacle_m` left of the lane centre: (state, obstacle rows)."""
    x = np.zeros(NX)
    x[State.VX] = 20.0
    for _ in range(20):
        x = ctl.step(x).x_plan[1].copy()
    return x, np.array([[x[State.X] + 30.0, y_obstacle_m, 0.0, 0.0, 0.7]])


def test_a_stalled_rti_step_is_judged_against_braking():
    """Linearised about the straight-ahead plan, the QP step swerves off the road and raises the merit at
    every step size: the line search keeps the guess, which would give the same QP forever (the car drove
    into the obstacle, every step reported converged). Now the guess is judged against braking."""
    ctl = NLPController(NLPSettings(solver="sqp-rti"), v_ref_mps=20.0)
    x, obs = _revealed_ahead(ctl, 0.3)
    first = ctl.step(x, obs)
    assert "every step raised the merit; braking applied" in first.status and first.fallback, first.status
    assert np.allclose(first.u_plan, np.clip(ctl.task.braking_sequence(x, T), ctl.u_lo, ctl.u_hi))
    executed = [x]
    for _ in range(50):
        plan = ctl.step(executed[-1], obs)
        executed.append(plan.x_plan[1].copy())
    X = np.array(executed)
    veh = ctl.vehicle
    gap = min(np.hypot(X[:, State.X] + o * np.cos(X[:, State.PSI]) - obs[0, 0],
                       X[:, State.Y] + o * np.sin(X[:, State.PSI]) - obs[0, 1]).min()
              for o in veh.ego_circle_offsets_m) - veh.ego_radius_m - obs[0, 4]
    assert gap > 0, gap  # the next steps start from the braking plan and improve it
    never = NLPController(NLPSettings(solver="sqp-rti", unconverged="fallback"), v_ref_mps=20.0)
    x, obs = _revealed_ahead(never, 0.3)
    assert never.step(x, obs).fallback


def test_rti_falls_back_on_an_extreme_state_instead_of_raising(rti):
    x, _ = obstacle_problem()
    rti.reset()
    rti.step(x)
    x[State.VX] = 1e200  # a glitching estimate: its eigen-decomposition does not converge
    plan = rti.step(x)
    assert plan.fallback and plan.status.startswith("solver error"), plan.status


def test_rti_needs_its_warm_start_and_rows_of_five_obstacles(rti):
    with pytest.raises(ValueError, match="NLPSettings.warm_start"):
        NLPSettings(solver="sqp-rti", warm_start=False)
    x, obs = obstacle_problem()
    with pytest.raises(ValueError, match=r"rows \(n, 5\).*\(5, 4\)"):
        rti.step(x, np.zeros((5, 4)))  # the radius forgotten: 20 numbers are not 4 obstacles
    assert not rti.step(x, obs[0]).fallback  # one row of five is one obstacle


def test_optimality_check_takes_the_controllers_horizon_and_step():
    from mmppi.settings import MPPISettings
    from scenarios.optimality import OptimalityCheck

    check = OptimalityCheck(MPPISettings(horizon=40, dt_s=0.1, n_obstacles=3), v_ref_mps=20.0)
    s = check.nlp.settings
    assert (s.horizon, s.dt_s, s.n_obstacles) == (40, 0.1, 3)
    x, obs = obstacle_problem()
    check.check(x, obs, np.zeros((40, NU)))  # was a shape error: the NLP had the default 50 steps
    assert check.summary()["solved"] == 1


def test_setting_applies_the_shared_settings_to_the_nlp():
    import dataclasses

    from mmppi.settings import ControllerSettings
    from scenarios import cli
    from scenarios.user_files import UserFiles

    assert cli.SHARED_SETTINGS == {f.name for f in dataclasses.fields(ControllerSettings)}
    args = cli.build_parser().parse_args(["run", "dlc-ttc2.0", "--controller", "nlp", "--setting",
                                          "horizon=20", "--setting", "temperature=30"])
    mppi, nlp, overrides = cli._settings_for(args, UserFiles.load(None, None), sampling=False)
    assert nlp.horizon == 20 and mppi.horizon == 20 and mppi.temperature == 30
    assert cli.unread_settings("nlp", overrides) == [
        "temperature only change(s) the sampling controllers, not the NLP MPC (its own settings: "
        "--nlp-settings)"]
    assert cli.unread_settings("mppi", {"mode_split": [1, 0, 0, 0], "horizon": 20}) == [
        "mode_split only change(s) MMPPI: the mppi baseline has no modes"]
    assert cli.unread_settings("mmppi", overrides) == []
