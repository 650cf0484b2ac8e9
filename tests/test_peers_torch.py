"""The torch translation of our step (the peers' model, benchmarks/peers.py) equals our step."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from benchmarks.peers import torch_step, torch_step_source  # noqa: E402
from model import build_step  # noqa: E402
from model.vehicle import State  # noqa: E402


@pytest.fixture(scope="module")
def model():
    sm = build_step(n_obstacles=2)
    p = sm.default_p(obstacles=((45.0, 0.4, 0.0, 0.0, 1.0), (75.0, 3.5, -2.0, 0.5, 1.0)), v_ref_mps=25.0)
    return sm, p


def _states_and_inputs(sm, n, seed):
    rng = np.random.default_rng(seed)
    x = np.tile(sm.x0_example(20.0), (n, 1))
    x[:, State.X] += rng.uniform(0, 60, n)
    x[:, State.Y] += rng.uniform(-3, 3, n)
    x[:, State.PSI] += rng.uniform(-0.3, 0.3, n)
    x[:, State.VX] = rng.uniform(2.0, 35.0, n)
    x[:, State.VY] = rng.uniform(-1.5, 1.5, n)
    x[:, State.R] = rng.uniform(-0.6, 0.6, n)
    x[:, State.DELTA] = rng.uniform(-0.3, 0.3, n)
    x[:, State.AX] = rng.uniform(-9, 4, n)
    u = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-20, 20, n)]
    return x, u


@pytest.mark.parametrize("dtype, tol", [("float64", 1e-7), ("float32", 1e-4)])
def test_torch_step_equals_our_step(model, dtype, tol):
    sm, p = model
    x, u = _states_and_inputs(sm, 400, seed=1)
    step = torch_step(sm.fn)
    for k in (0, 17, 49):
        tx = torch.tensor(x, dtype=getattr(torch, dtype))
        tu = torch.tensor(u, dtype=getattr(torch, dtype))
        x_next, cost = step(tx, tu, k, [float(v) for v in p])
        for i in range(len(x)):
            ref_x, ref_c = sm.fn(x[i], u[i], k, p)
            ref_x, ref_c = np.asarray(ref_x).ravel(), float(ref_c)
            scale = np.maximum(np.abs(ref_x), 1.0)
            assert np.all(np.abs(x_next[i].double().numpy() - ref_x) / scale < tol), (k, i)
            assert abs(float(cost[i]) - ref_c) / max(abs(ref_c), 1.0) < tol, (k, i, float(cost[i]), ref_c)


def test_an_op_without_a_torch_form_is_named():
    ca = pytest.importorskip("casadi")
    x, u, k, p = (ca.SX.sym(n) for n in "xukp")
    f = ca.Function("f", [x, u, k, p], [ca.fmod(x * u, 2.0), x])
    with pytest.raises(ValueError, match="OP_FMOD"):
        torch_step_source(f)


def test_the_peer_ratio_is_to_our_fastest_step_of_the_same_run(monkeypatch):
    import benchmarks.peers as peers

    pytest.importorskip("pytorch_mppi")
    monkeypatch.setattr(peers, "pytorch_mppi_bench", lambda device, *a: {"name": f"pytorch_mppi-{device}",
                                                                          "median_ms": 120.0})
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    ours = [{"name": n, "median_ms": t} for n, t in (
        ("mmppi-c-float32-step", 6.0), ("mppi-c-float32-step", 4.0), ("mmppi-cuda-float32-step", 3.0),
        ("mmppi-cuda-float32-graph-step", 0.4), ("mmppi-cuda-float32-graph-split-step", 0.3),
        ("mppi-cuda-float32-graph-step", 0.2))]
    cpu, gpu = peers.peer_rows(ours, verbose=False)
    assert cpu["ratio_to_mmppi"] == pytest.approx(20.0) and cpu["ratio_to_mppi"] == pytest.approx(30.0)
    assert gpu["ours_mmppi"] == "mmppi-cuda-float32-graph-split-step"
    assert gpu["ratio_to_mmppi"] == pytest.approx(400)
    assert gpu["ours_mppi"] == "mppi-cuda-float32-graph-step" and gpu["ratio_to_mppi"] == pytest.approx(600)
