"""Generated NLP derivatives: the compiled per-stage functions against CasADi's own AD of the SX NLP, and the
IPOPT solution with them against the one with CasADi's derivatives."""

import math

import casadi as ca
import numpy as np
import pytest

from codegen.external import compile_external, external_source
from mmppi.nlp import NLPController, NLPSettings
from mmppi.nlp_derivatives import check_derivatives
from mmppi.nlp_problem import generated_nlp, stage_functions, transcribe
from mmppi.task import ControllerTask
from model.vehicle import NU, NX, State

T = 50


@pytest.fixture(scope="module")
def problem():
    tr = transcribe(T, 2, 4, hard_obstacles=True)
    x0 = np.zeros(NX)
    x0[State.VX] = 20.0
    obstacles = np.array([[40.0, -0.2, 0.0, 0.0, 0.7], [60.0, 3.0, -2.0, 0.5, 0.5]])  # both slots active
    p, _ = ControllerTask(v_ref_mps=20.0).params(x0, obstacles)
    return tr, x0, p


def random_points(tr, x0, p, n, seed=0):
    """Points around the rollout of random inputs: states, inputs and multipliers all perturbed."""
    rng = np.random.default_rng(seed)
    points = []
    for _ in range(n):
        U = rng.normal(size=(T, NU)) * [0.2, 3.0]
        X, _ = tr.roll(x0, U, p)
        w = tr.pack(X, U) + rng.normal(size=tr.n_w) * 0.05
        points.append((w, np.r_[x0, p], float(rng.uniform(0.1, 2.0)), rng.normal(size=tr.n_g) * 10))
    return points


@pytest.mark.parametrize("compiled", [True, False], ids=["compiled", "casadi-vm"])
def test_assembled_derivatives_match_casadi_ad(problem, compiled):
    tr, x0, p = problem
    _, options = generated_nlp(tr, compiled=compiled)
    err = check_derivatives(tr.nlp, options, random_points(tr, x0, p, 4))
    print(err)
    assert max(err.values()) < 1e-9, err


def test_penalty_only_problem_has_no_collision_functions():
    tr = transcribe(T, 2, 4, hard_obstacles=False)
    assert tr.n_h == 0 and [f.name() for f in stage_functions(tr)] == ["nlp_stage", "nlp_stage_jac",
                                                                        "nlp_stage_hess"]
    x0 = np.zeros(NX)
    x0[State.VX] = 15.0
    p, _ = ControllerTask().params(x0, np.zeros((0, 5)))
    _, options = generated_nlp(tr, compiled=False)
    assert max(check_derivatives(tr.nlp, options, random_points(tr, x0, p, 2)).values()) < 1e-9


def test_generated_and_casadi_derivatives_give_the_same_solution():
    # monotone barrier: IPOPT's adaptive update amplifies the 1e-15 differences of the two derivative sources
    # into different iterates (docs/nlp.md); the monotone one follows the same path to the same optimum
    x0 = np.zeros(NX)
    x0[State.VX] = 20.0
    obs = np.array([[40.0, -0.2, 0.0, 0.0, 0.7]])
    plans = {}
    for d in ("generated", "casadi"):
        ctl = NLPController(NLPSettings(max_wall_time_s=math.inf, derivatives=d, mu_strategy="monotone"),
                            v_ref_mps=20.0)
        plans[d] = ctl.step(x0, obs, shift=False)
        assert not plans[d].fallback, plans[d].status
    a, b = plans["generated"], plans["casadi"]
    assert abs(a.cost - b.cost) <= 1e-8 * abs(b.cost)
    assert np.abs(a.x_plan - b.x_plan).max() < 1e-6 and np.abs(a.u_plan - b.u_plan).max() < 1e-6


def test_compile_external_is_generic_and_checks_names():
    x = ca.SX.sym("x", 2)
    f = ca.Function("ext_test_f", [x], [ca.sin(x[0]) * x[1], ca.jacobian(ca.sin(x[0]) * x[1], x)])
    ext = compile_external([f], "ext_test")["ext_test_f"]
    v = np.array([0.3, -2.0])
    for a, b in zip(ext(v), f(v), strict=True):
        assert np.abs(np.asarray(a) - np.asarray(b)).max() < 1e-15
    with pytest.raises(ValueError, match="unique"):
        external_source([f, f])


def test_fatrop_needs_casadi_derivatives():
    with pytest.raises(ValueError, match="NLPSettings.derivatives"):
        NLPSettings(solver="fatrop", hard_obstacles=False)
    with pytest.raises(ValueError, match="NLPSettings.derivatives"):
        NLPSettings(derivatives="finite-differences")
    NLPSettings(solver="fatrop", hard_obstacles=False, derivatives="casadi")
