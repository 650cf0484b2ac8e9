"""The real vehicle `step` (full cost, two obstacles) through codegen: c and generated sources vs CasADi.

Error metric as in `test_codegen_ops`: |got - ref| / max(|ref|, 1). Inputs are fresh random draws from
realistic ranges every run (seed printed by the `rng` fixture).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from test_codegen_ops import rel_err  # noqa: E402

import codegen  # noqa: E402
from mmppi.evaluator import GENERATED_DIR, generate_sources, model_name, rollout_evaluator  # noqa: E402
from model import VehicleParams, build_step  # noqa: E402
from model.vehicle import NX, State  # noqa: E402

SM = build_step(n_obstacles=2)
T = 50
LO = np.array([-50, -10, -np.pi, 3, -2, -1, 0, -0.45, -9])
HI = np.array([150, 10, np.pi, 40, 2, 1, 200, 0.45, 3])


def random_p(rng):
    obstacles = np.column_stack([rng.uniform(0, 120, 2), rng.uniform(-2, 6, 2), rng.uniform(-5, 5, 2),
                                 rng.uniform(-3, 3, 2), rng.uniform(0.3, 2.0, 2)])
    return SM.default_p(vehicle=VehicleParams(mu=float(rng.uniform(0.3, 1.0))), obstacles=obstacles,
                        v_ref_mps=float(rng.uniform(10, 30)))


def step_inputs(rng, n):
    x = rng.uniform(LO, HI, (n, NX))
    u = rng.uniform(-1, 1, (n, 2)) * [1.0, 25.0]
    k = rng.integers(0, T, (n, 1)).astype(float)
    p = np.stack([random_p(rng) for _ in range(n)])
    return x, u, k, p


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_real_step_matches_casadi(rng, dtype):
    x, u, k, p = step_inputs(rng, 400)
    if dtype == "float32":  # compare on inputs both can represent exactly
        x, u, k, p = (a.astype(np.float32).astype(np.float64) for a in (x, u, k, p))
    ref = codegen.compile(SM.fn, backend="casadi")(x, u, k, p)
    got = codegen.compile(SM.fn, backend="c", dtype=dtype)(x, u, k, p)
    x_err, c_err = rel_err(got[0], ref[0]).max(), rel_err(got[1], ref[1]).ravel()
    if dtype == "float64":
        assert x_err < 1e-12 and c_err.max() < 1e-12, (x_err, c_err.max())
    else:
        assert x_err < 1e-5, x_err
        # the indicator terms are steps: an argument within float32 rounding of its threshold may flip
        # (a cost jump of a whole weight); such samples are rare and reported, the rest within 1e-5
        within = np.mean(c_err < 1e-5)
        assert within >= 0.99, f"{within:.3%} within 1e-5, worst {c_err.max():.2e}"


def rollout_args(rng, k=2600):
    x0 = np.zeros(NX)
    x0[State.VX] = rng.uniform(15, 30)
    p = np.stack([random_p(rng) for _ in range(4)])
    u_mean = rng.normal(0, 1, (4, T, 2)) * [0.1, 2.0]
    eps = rng.normal(0, 1, (T, 2, k)) * np.array([0.1, 4.0])[None, :, None]
    group = np.repeat(np.arange(4), k // 4).astype(np.int32)
    lo, hi = SM.u_bounds()
    return x0, u_mean, eps, group, p, lo, hi


def test_real_rollout_float32_costs_within_1e3(rng):
    args = rollout_args(rng)
    ref = codegen.compile_rollout(SM.fn, T, backend="casadi", dtype="float64")(*args)
    got = rollout_evaluator("c", "float32", T)(*args)
    err = rel_err(got.cost, ref.cost)
    share = np.mean(err < 1e-3)
    print(f"float32 rollout: {share:.2%} of samples within 1e-3, worst {err.max():.2e}")
    assert share >= 0.99, f"{share:.2%} within 1e-3 (worst {err.max():.2e})"


def test_generated_sources_are_current_and_load(rng):
    directory = GENERATED_DIR / model_name(2, 4)
    assert generate_sources(2, 4).stale_files(directory) == [], "run `mmppi codegen`"
    ev = codegen.load_rollout(directory, backend="c", dtype="float64", horizon=T)
    args = rollout_args(rng, k=64)
    ref = codegen.compile_rollout(SM.fn, T, backend="casadi", dtype="float64")(*args, want_traj=True)
    res = ev(*args, want_traj=True)
    assert rel_err(res.cost, ref.cost).max() < 1e-10 and rel_err(res.traj, ref.traj).max() < 1e-10


def test_stale_committed_kernels_are_replaced_by_fresh_ones_with_a_warning(monkeypatch):
    # a change to model/ without `mmppi codegen` used to run the committed (older) kernels silently
    import casadi as ca

    import mmppi.evaluator as evaluator
    import model

    real = model.build_step(n_obstacles=2, n_path_segments=4)
    x, u, k, p = (ca.SX.sym(n, real.fn.size1_in(i)) for i, n in enumerate(("x", "u", "k", "p")))
    x_next, cost = real.fn(x, u, k, p)
    edited = ca.Function(real.fn.name(), [x, u, k, p], [x_next, 2.0 * cost])
    monkeypatch.setattr(model, "build_step", lambda **kw: type("SM", (), {"fn": edited})())
    monkeypatch.setattr(evaluator, "generate_sources", lambda *a: "fresh")
    evaluator.committed_sources.cache_clear()
    try:
        with pytest.warns(UserWarning, match="stale .* run `mmppi codegen`"):
            assert evaluator.committed_sources(2, 4) == "fresh"
    finally:
        evaluator.committed_sources.cache_clear()
    monkeypatch.undo()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the real model: the committed kernels, no warning
        assert evaluator.committed_sources(2, 4).spec["function_sha256"]
