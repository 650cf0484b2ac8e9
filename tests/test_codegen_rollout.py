"""Rollout and step evaluation on the toy vehicle step: C backend against CasADi, NaN, shapes, buffers.

Error metric as in ``test_codegen_ops``: ``|got - ref| / max(|ref|, 1)``.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from conftest import TOY_NP, TOY_NU, TOY_NX, TOY_U_HI, TOY_U_LO, toy_params, toy_x0  # noqa: E402
from test_codegen_ops import rel_err  # noqa: E402

import codegen  # noqa: E402
from codegen.build import vectorization_report  # noqa: E402
from codegen.kernels import rollout_source  # noqa: E402
from codegen.ops import Style  # noqa: E402

T = 50


def step_inputs(rng, n):
    """Random states, inputs, step indices and parameters around the toy's operating point."""
    x = toy_x0() + rng.normal(0, 1, (n, TOY_NX)) * [5, 2, 0.3, 5, 0.5, 0.3, 0.1, 1, 5]
    u = rng.uniform(TOY_U_LO, TOY_U_HI, (n, TOY_NU))
    k = rng.integers(0, T, (n, 1)).astype(float)
    p = toy_params() * rng.uniform(0.8, 1.2, (n, TOY_NP))
    return x, u, k, p


def rollout_inputs(rng, k=515, m=3):
    """Rollout arguments: K samples (not a block multiple), M groups with different speeds and weights."""
    p = np.tile(toy_params(), (m, 1)) * rng.uniform(0.9, 1.1, (m, TOY_NP))
    p[:, 35] = rng.uniform(10, 25, m)
    u_mean = rng.normal(0, 0.1, (m, T, TOY_NU))
    eps = rng.normal(0, 1, (T, TOY_NU, k)) * np.array([0.2, 3.0])[None, :, None]
    group = rng.integers(0, m, k)
    return toy_x0(), u_mean, eps, group, p, TOY_U_LO, TOY_U_HI


@pytest.fixture(scope="module")
def evaluators(toy_step):
    """Compiled rollout evaluators (built once per module)."""
    return {
        "casadi": codegen.compile_rollout(toy_step, T, backend="casadi", dtype="float64"),
        "c64": codegen.compile_rollout(toy_step, T, backend="c", dtype="float64"),
        "c32": codegen.compile_rollout(toy_step, T, backend="c", dtype="float32"),
    }


@pytest.mark.parametrize("dtype, tol", [("float64", 1e-12), ("float32", 1e-5)])
def test_step_matches_casadi(toy_step, rng, dtype, tol):
    x, u, k, p = step_inputs(rng, 1000)
    if dtype == "float32":
        x, u, k, p = (a.astype(np.float32).astype(np.float64) for a in (x, u, k, p))
    ref = codegen.compile(toy_step, backend="casadi")(x, u, k, p)
    got = codegen.compile(toy_step, backend="c", dtype=dtype)(x, u, k, p)
    for name, g, r in zip(("x_next", "cost"), got, ref, strict=True):
        err = rel_err(g, r)
        assert np.isfinite(r).all()
        assert err.max() <= tol, f"{dtype} {name}: worst error {err.max():.3g} at {np.argmax(err)}"


@pytest.mark.parametrize("layout", ["random", "contiguous"])
def test_rollout_float64_matches_casadi(evaluators, rng, layout):
    """Random groups exercise the C kernel's mixed-group blocks, contiguous groups its one-group blocks."""
    args = list(rollout_inputs(rng))
    if layout == "contiguous":
        args[3] = np.sort(args[3])
    ref = evaluators["casadi"](*args, want_u=True, want_traj=True)
    got = evaluators["c64"](*args, want_u=True, want_traj=True)
    assert np.isfinite(ref.cost).all()
    for name in ("cost", "u_used", "traj"):
        err = rel_err(getattr(got, name), getattr(ref, name))
        # 50 chained float64 steps, gcc's FMA contraction against CasADi's plain evaluation: the inputs are
        # random per run, and seed 3791693362 reaches 1.12e-11 on traj (1e-11 was too tight)
        assert err.max() <= 1e-10, f"{name}: worst error {err.max():.3g}"


def test_rollout_float32_costs_within_1e3_for_99_percent(evaluators, rng):
    args = list(rollout_inputs(rng, k=2000))
    args[3][:1000] = np.sort(args[3][:1000])  # half one-group blocks, half mixed
    ref = evaluators["casadi"](*args)
    got = evaluators["c32"](*args)
    rel = np.abs(got.cost.astype(np.float64) - ref.cost) / np.abs(ref.cost)
    frac = np.mean(rel <= 1e-3)
    print(f"float32 rollout: worst relative cost error {rel.max():.3g}, {100 * frac:.2f}% within 1e-3")
    assert frac >= 0.99, f"only {100 * frac:.2f}% of samples within 1e-3 (worst {rel.max():.3g})"


def test_outputs_fully_written_into_poisoned_buffers(evaluators, rng):
    args = rollout_inputs(rng, k=77)
    for key in ("c32", "c64", "casadi"):
        ev = evaluators[key]
        out = ev.alloc(77, want_u=True, want_traj=True)
        for a in (out.cost, out.u_used, out.traj):
            a.fill(np.nan)
        res = ev(*args, want_u=True, want_traj=True, out=out)
        assert res.cost is out.cost and res.traj is out.traj
        for name in ("cost", "u_used", "traj"):
            assert np.isfinite(getattr(out, name)).all(), f"{key}: {name} not fully written"
        np.testing.assert_array_equal(
            out.traj[0], np.broadcast_to(args[0][:, None], (TOY_NX, 77)).astype(ev.dtype)
        )


def test_buffers_reused_across_calls(evaluators, rng):
    ev = evaluators["c32"]
    args = rollout_inputs(rng, k=64)
    args32 = [
        a.astype(np.float32) if a.dtype.kind == "f" else a.astype(np.int32) for a in map(np.asarray, args)
    ]
    out = ev.alloc(64)
    first = ev(*args32, out=out).cost.copy()
    second = ev(*args32, out=out)
    assert second.cost is out.cost and np.array_equal(first, out.cost)
    assert second.u_used is None and second.traj is None


@pytest.mark.parametrize("key", ["c32", "c64", "casadi"])
def test_nan_in_gives_nan_out(evaluators, rng, key):
    ev = evaluators[key]
    x0, u_mean, eps, group, p, lo, hi = rollout_inputs(rng, k=40)
    eps_nan = eps.copy()
    eps_nan[7, 1, 5] = np.nan  # one input of one sample at one step
    x0_nan = x0.copy()
    res = ev(x0, u_mean, eps_nan, group, p, lo, hi, want_u=True, want_traj=True)
    assert np.isnan(res.cost[5]) and np.isnan(res.u_used[7, 1, 5]) and np.isnan(res.traj[8:, :, 5]).any()
    others = np.delete(np.arange(40), 5)
    assert np.isfinite(res.cost[others]).all()
    x0_nan[3] = np.nan
    res = ev(x0_nan, u_mean, eps, group, p, lo, hi)
    assert np.isnan(res.cost).all()
    res = ev(x0, u_mean, eps, group, p, np.array([np.nan, lo[1]]), hi)
    assert np.isnan(res.cost).all()
    p_nan = p.copy()
    p_nan[group[0], 16] = np.nan  # a cost weight of one group
    res = ev(x0, u_mean, eps, group, p_nan, lo, hi)
    assert np.isnan(res.cost[group == group[0]]).all() and np.isfinite(res.cost[group != group[0]]).all()


@pytest.mark.parametrize("key", ["c32", "casadi"])
def test_bad_shapes_and_dtypes(evaluators, rng, key):
    ev = evaluators[key]
    x0, u_mean, eps, group, p, lo, hi = rollout_inputs(rng, k=10)
    cases = [
        ((x0[:5], u_mean, eps, group, p, lo, hi), r"x0: expected shape \(9,\)"),
        ((x0, u_mean[:, :10], eps, group, p, lo, hi), r"u_mean: expected shape \(\*, 50, 2\)"),
        ((x0, u_mean, eps[:, :, None], group, p, lo, hi), r"eps: expected shape \(50, 2, \*\)"),
        ((x0, u_mean, eps, group[:9], p, lo, hi), r"group: expected shape \(10,\)"),
        ((x0, u_mean, eps, group.astype(float), p, lo, hi), "group: expected an integer array"),
        ((x0, u_mean, eps, group, p[:2], lo, hi), r"p: expected shape \(3, 60\)"),
        ((x0, u_mean, eps, group, p, lo[:1], hi), r"u_lo: expected shape \(2,\)"),
        ((x0.astype(int), u_mean, eps, group, p, lo, hi), "x0: expected a floating-point array"),
        ((x0, u_mean, eps, group + 3, p, lo, hi), r"group: every entry must be in \[0, M\)"),
        ((x0, u_mean, eps, group, p, hi, lo), r"u_lo > u_hi: .*\(swapped\?\)"),
    ]
    for args, msg in cases:
        with pytest.raises(ValueError, match=msg):
            ev(*args)
    with pytest.raises(ValueError, match=r"out.cost: expected a C-contiguous"):
        ev(x0, u_mean, eps, group, p, lo, hi, out=ev.alloc(11))
    with pytest.raises(ValueError, match=r"out.traj"):
        ev(x0, u_mean, eps, group, p, lo, hi, want_traj=True, out=ev.alloc(10))


def test_bad_step_signature():
    x = ca.SX.sym("x", 3)
    f = ca.Function("f", [x], [x])
    with pytest.raises(ValueError, match=r"step\(x\[nx\], u\[nu\], k\[1\], p\[np\]\)"):
        codegen.compile_rollout(f, 5)


def test_threads_give_identical_results(toy_step, rng):
    args = rollout_inputs(rng, k=300)
    one = codegen.compile_rollout(toy_step, T, dtype="float32", threads=1)(*args).cost
    two = codegen.compile_rollout(toy_step, T, dtype="float32", threads=2)(*args).cost
    assert np.array_equal(one, two)


def test_empty_batch(evaluators, rng):
    x0, u_mean, eps, group, p, lo, hi = rollout_inputs(rng, k=0)
    for key in ("c32", "casadi"):
        assert evaluators[key](x0, u_mean, eps, group, p, lo, hi).cost.shape == (0,)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_sample_loop_is_vectorized(toy_step, dtype):
    """gcc's -fopt-info-vec must report the `#pragma omp simd` loop around the inlined step as vectorized."""
    src, _ = rollout_source(toy_step, Style("c", dtype))
    # gcc reports a loop at the first statement of its body: the inlined step call. Both step loops (the
    # one-group block and the mixed block) must vectorize.
    lines = src.splitlines()
    calls = [i + 1 for i, s in enumerate(lines) if "_step(&xs[0][b]" in s]
    assert len(calls) == 2
    report = vectorization_report(src)
    for call in calls:
        assert re.search(rf":{call}:\d+: optimized: loop vectorized", report), (call, report)
