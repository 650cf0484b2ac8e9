"""CUDA backend.

PTX compile checks run wherever nvcc exists (no GPU needed), so a CUDA compile error fails CI; the
``cuda``-marked tests run the kernels and skip cleanly without CuPy or a GPU.
"""

from __future__ import annotations

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

from test_codegen_ops import NVCC, all_ops_function, nvcc_ptx, random_inputs, rel_err  # noqa: E402
from test_codegen_rollout import T, rollout_inputs  # noqa: E402

import codegen  # noqa: E402
from codegen.kernels import rollout_source  # noqa: E402
from codegen.ops import Style  # noqa: E402


@pytest.mark.skipif(NVCC is None, reason="nvcc not installed")
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_rollout_cuda_source_compiles_to_ptx(toy_step, tmp_path, dtype):
    src, _ = rollout_source(toy_step, Style("cuda", dtype))
    assert "#include" not in src
    ptx = nvcc_ptx(src, tmp_path / f"rollout_{dtype}.cu")
    assert ".entry toy_step_rollout" in ptx
    for kernel in ("dynamics", "stage_cost", "sum_stages"):  # the split form of the same rollout
        assert f".entry toy_step_{kernel}" in ptx
    if dtype == "float32":
        # (the PTX itself has a few f64 ops: CUDA's sinf/cosf reduce huge arguments in double)
        assert "double" not in src


def _cupy():
    cupy = pytest.importorskip("cupy")
    try:
        if cupy.cuda.runtime.getDeviceCount() < 1:
            pytest.skip("no CUDA device")
    except Exception as err:  # no driver
        pytest.skip(f"no CUDA device ({err})")
    return cupy


@pytest.mark.cuda
@pytest.mark.parametrize("dtype, tol", [("float64", 1e-12), ("float32", 1e-5)])
def test_cuda_map_matches_casadi(rng, dtype, tol):
    cp = _cupy()
    fn = all_ops_function()
    a, b, c = (x.astype(np.float32).astype(np.float64) for x in random_inputs(rng))
    ref = codegen.compile(fn, backend="casadi")(a, b, c)
    got = codegen.compile(fn, backend="cuda", dtype=dtype)(*(cp.asarray(x) for x in (a, b, c)))
    for g, r in list(zip(got, ref, strict=True))[:2]:  # erfinv (third output) differs from CasADi's
        assert rel_err(cp.asnumpy(g), r).max() <= tol


def test_split_step_computes_the_step(toy_step, rng):
    from codegen.kernels import split_step

    dyn, cost = split_step(toy_step)
    assert dyn.n_out() == cost.n_out() == 1 and dyn.n_instructions() < toy_step.n_instructions()
    for _ in range(5):
        ins = [rng.normal(size=toy_step.sparsity_in(i).shape) for i in range(toy_step.n_in())]
        x_next, c = toy_step(*ins)
        assert np.array_equal(np.asarray(dyn(*ins)), np.asarray(x_next))
        assert float(cost(*ins)) == float(c)


@pytest.mark.cuda
@pytest.mark.parametrize("split", [False, True], ids=["fused", "split"])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_cuda_rollout_matches_c(toy_step, rng, dtype, split):
    cp = _cupy()
    args = rollout_inputs(rng, k=1000)
    ref = codegen.compile_rollout(toy_step, T, backend="c", dtype="float64")(
        *args, want_u=True, want_traj=True
    )
    ev = codegen.compile_rollout(toy_step, T, backend="cuda", dtype=dtype, split=split)
    dev = [cp.asarray(a) for a in args]
    out = ev.alloc(1000, want_u=True, want_traj=True)
    for a in (out.cost, out.u_used, out.traj):
        a.fill(cp.nan)
    res = ev(*dev, want_u=True, want_traj=True, out=out)
    assert isinstance(res.cost, cp.ndarray) and res.cost is out.cost
    cost = cp.asnumpy(res.cost).astype(np.float64)
    assert np.isfinite(cp.asnumpy(res.traj)).all() and np.isfinite(cp.asnumpy(res.u_used)).all()
    rel = np.abs(cost - ref.cost) / np.abs(ref.cost)
    if dtype == "float64":
        assert rel.max() <= 1e-11
    else:
        assert np.mean(rel <= 1e-3) >= 0.99, f"worst {rel.max():.3g}"


@pytest.mark.cuda
@pytest.mark.parametrize("split", [False, True], ids=["fused", "split"])
def test_cuda_rollout_nan_and_bad_group(toy_step, rng, split):
    cp = _cupy()
    x0, u_mean, eps, group, p, lo, hi = rollout_inputs(rng, k=64)
    eps[3, 0, 7] = np.nan
    group[9] = 99  # out of range: the kernel poisons that sample instead of reading out of bounds
    ev = codegen.compile_rollout(toy_step, T, backend="cuda", dtype="float32", split=split)
    res = ev(*(cp.asarray(a) for a in (x0, u_mean, eps, group, p, lo, hi)))
    cost = cp.asnumpy(res.cost)
    assert np.isnan(cost[7]) and np.isnan(cost[9])
    assert np.isfinite(np.delete(cost, [7, 9])).all()
