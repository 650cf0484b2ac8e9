"""Controllers and samplers on the GPU (cuda backend) against the c backend. Skips without CuPy or a GPU."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ego_state

from mmppi.controller import MPPI, MultiModalMPPI
from mmppi.sampling import GaussianSampler, SobolSampler
from mmppi.settings import MPPISettings

pytestmark = pytest.mark.cuda
SIGMA = np.array([0.1, 4.0])


@pytest.fixture(scope="module")
def cp():
    cupy = pytest.importorskip("cupy")
    try:
        if cupy.cuda.runtime.getDeviceCount() < 1:
            pytest.skip("no CUDA device")
    except Exception as err:  # noqa: BLE001 - no driver
        pytest.skip(f"no CUDA device ({err})")
    return cupy


@pytest.mark.parametrize("kind", ["sobol", "gaussian"])
def test_samplers_match_c(cp, kind):
    if kind == "sobol":
        gpu, cpu = (SobolSampler(50, SIGMA, 1024, b, seed=5) for b in ("cuda", "c"))
    else:
        gpu, cpu = (GaussianSampler(50, SIGMA, b, seed=5) for b in ("cuda", "c"))
    counts = [1024, 512, 512] if kind == "sobol" else [2048]
    a, b = gpu.sample(counts), cpu.sample(counts)
    assert isinstance(a, cp.ndarray)
    err = np.abs(cp.asnumpy(a) - b) / SIGMA[None, :, None]
    assert err.max() < 5e-5, err.max()  # CUDA's normcdfinvf vs Giles' erfinv, same 23-bit uniforms


@pytest.mark.parametrize("cls", [MultiModalMPPI, MPPI])
def test_controller_cuda_agrees_with_c_statistically(cp, cls):
    obstacle = [45.0, 0.0, 0.0, 0.0, 1.0]
    costs = {}
    for backend in ("c", "cuda"):
        c = []
        for seed in range(3):
            ctl = cls(MPPISettings(backend=backend, seed=seed), v_ref_mps=25.0)
            for _ in range(6):
                plan = ctl.step(ego_state(25.0), [obstacle], shift=False)
            assert isinstance(plan.u_plan, np.ndarray) and isinstance(plan.x_plan, np.ndarray)
            assert not plan.fallback and np.all(np.isfinite(plan.x_plan))
            c.append(plan.cost)
        costs[backend] = np.array(c)
    # same algorithm, different random numbers: the plans' costs agree within their seed-to-seed spread
    spread = max(np.ptp(costs["c"]), np.ptp(costs["cuda"]), 0.05 * costs["c"].mean())
    assert abs(costs["c"].mean() - costs["cuda"].mean()) <= 2 * spread, costs


def test_gpu_mode_weights_match_cpu(cp):
    from mmppi.weights import GpuModeWeights, block_stats, effective_sample_size, importance_weights

    rng = np.random.default_rng(0)
    counts = [1040, 520, 520, 520]
    costs = rng.uniform(100, 400, sum(counts)).astype(np.float32)
    costs[5], costs[1100] = np.nan, np.inf
    u = rng.normal(size=(100, sum(counts))).astype(np.float32)
    w, rho, log_eta, ess, means = GpuModeWeights("float32")(cp.asarray(costs), counts, 10.0, cp.asarray(u))
    start = 0
    for i, n in enumerate(counts):
        sl = slice(start, start + n)
        start += n
        w_ref, rho_ref = importance_weights(costs[sl].astype(float), 10.0)
        np.testing.assert_allclose(cp.asnumpy(w[sl]), w_ref, rtol=1e-4, atol=1e-7)
        assert rho[i] == pytest.approx(rho_ref)
        assert log_eta[i] == pytest.approx(block_stats(costs[sl].astype(float), 10.0)[2], rel=1e-4)
        assert ess[i] == pytest.approx(effective_sample_size(w_ref), rel=1e-4)
        np.testing.assert_allclose(cp.asnumpy(means[i]), u[:, sl] @ w_ref, rtol=1e-4, atol=1e-5)


def test_gpu_weights_at_a_vanishing_temperature_and_a_blend_without_a_failed_block(cp):
    # lambda = 1e-40: lambda^-1 is inf in float32, and the best sample must still get weight 1, not 0 * inf
    from mmppi.device_step import DeviceStep
    from mmppi.weights import GpuModeWeights

    costs = cp.asarray(np.array([3.0, 1.0, 2.0, 5.0], np.float32))
    u = cp.asarray(np.arange(8, dtype=np.float32).reshape(2, 4))
    w, rho, _, ess, means = GpuModeWeights("float32")(costs, [2, 2], 1e-40, u)
    np.testing.assert_array_equal(cp.asnumpy(w), [0.0, 1.0, 1.0, 0.0])
    np.testing.assert_array_equal(ess, [1.0, 1.0])
    # shares_blend: block 1 has no finite cost (rho inf) and a NaN mean; the blend is block 0's mean
    ctl = MultiModalMPPI(MPPISettings(samples=64, backend="cuda"))
    k = DeviceStep(ctl.ws).k["shares_blend"]
    M, D, S = 2, 3, 3  # S > M re-roll slots per role, as in the workspace
    rho = cp.asarray(np.array([1.0, np.inf], np.float32))
    eta = cp.asarray(np.array([1.0, 0.0], np.float32))
    lam = cp.asarray(np.array([10.0], np.float32))
    mean = cp.asarray(np.array([[0.1, 0.2, 0.3], [np.nan, np.nan, np.nan]], np.float32))
    shares, blend = cp.empty(M, np.float32), cp.empty(D, np.float32)
    r_means = cp.empty((2 * S + 1, D), np.float32)
    k((1,), (128,), (rho, eta, lam, mean, np.int32(M), np.int32(D), np.int32(S), shares, blend, r_means))
    np.testing.assert_array_equal(cp.asnumpy(shares), [1.0, 0.0])
    np.testing.assert_allclose(cp.asnumpy(blend), [0.1, 0.2, 0.3])


def test_fast_math_rollout_and_controller(cp):
    """Opt-in NVRTC fast math: float32 rollout costs stay within 1e-3 of the exact float32 kernel."""
    from mmppi.evaluator import rollout_evaluator

    exact = rollout_evaluator("cuda", "float32", 50)
    fast = rollout_evaluator("cuda", "float32", 50, fast_math=True)
    assert fast is not exact and fast.fast_math
    rng = np.random.default_rng(1)
    ctl = MultiModalMPPI(MPPISettings(backend="cuda", cuda_fast_math=True), v_ref_mps=25.0)
    p, _ = ctl.task.params(ego_state(25.0), np.array([[45.0, 0.0, 0.0, 0.0, 1.0]]))
    eps = cp.asarray(rng.normal(0, 1, (50, 2, 2600)) * np.array([0.1, 4.0])[None, :, None], cp.float32)
    args = (ego_state(25.0), np.zeros((1, 50, 2)), eps, np.zeros(2600, np.int32), p[None, :], ctl.u_lo,
            ctl.u_hi)
    a, b = (cp.asnumpy(ev(*args).cost).astype(float) for ev in (exact, fast))
    rel = np.abs(a - b) / np.maximum(np.abs(a), 1.0)
    assert np.mean(rel < 1e-3) >= 0.99, rel.max()
    plan = ctl.step(ego_state(25.0), [[45.0, 0.0, 0.0, 0.0, 1.0]])
    assert not plan.fallback and np.all(np.isfinite(plan.x_plan))


def test_workspace_on_the_gpu_equals_the_c_one(cp):
    # the same staged state, rows and re-rolls on both backends (float32 arithmetic on both)
    obstacles = np.array([[45.0, 0.3, 0.0, 0.0, 1.0], [70.0, 3.5, 0.0, 0.0, 1.0]])
    ctls = {b: MultiModalMPPI(MPPISettings(backend=b, samples=512), v_ref_mps=25.0) for b in ("c", "cuda")}
    x = ego_state(25.0)
    seqs = np.random.default_rng(0).normal(scale=[0.05, 1.0], size=(4, 50, 2))
    out = {}
    for b, ctl in ctls.items():
        p, _ = ctl.task.params(x, obstacles)
        ctl.ws.load(x, p, {"prior": seqs[0], "brake": seqs[1]})
        rows = cp.asnumpy(ctl.ws.p_rows) if b == "cuda" else ctl.ws.p_rows
        out[b] = (rows, *ctl.ws.reroll(seqs, ["nominal", "safety", "nominal", "safety"]))
    assert np.array_equal(out["c"][0], out["cuda"][0])
    assert np.allclose(out["c"][1], out["cuda"][1], rtol=1e-4)
    assert np.allclose(out["c"][2], out["cuda"][2], atol=1e-3)
    plan = ctls["cuda"].step(x, obstacles)
    assert not plan.fallback and plan.timings_ms["rollout"] > 0


def _graph_pair(cls, **settings):
    return [cls(MPPISettings(backend="cuda", cuda_graph=g, seed=3, **settings), v_ref_mps=25.0)
            for g in (False, True)]


@pytest.mark.parametrize("cls", [MultiModalMPPI, MPPI])
def test_graph_step_equals_the_eager_step(cp, cls):
    """The captured-graph step (one upload, one replay, one download) computes what the eager launches do:
    same random words, same kernels; both splits of MMPPI (modes off, then on) captured and replayed."""
    eager, graph = _graph_pair(cls)
    assert graph.ws._device is not None and eager.ws._device is None
    far, near = [[300.0, 0.0, 0.0, 0.0, 1.0]], [[45.0, 0.3, 0.0, 0.0, 1.0]]
    beside = [[45.0, 2.6, 0.0, 0.0, 1.0]]  # modes active (TCPA < 2 s), but off the path: no mode relief
    reliefs = []
    for i, obstacles in enumerate([far] * 3 + [near] * 4 + [beside] * 2):
        graph.u_last = eager.u_last.copy()  # the same prior: float32 rounding of the blend must not pile up
        a, b = (ctl.step(ego_state(25.0), obstacles, shift=i % 2 == 0) for ctl in (eager, graph))
        assert not a.fallback and not b.fallback, (a.status, b.status)
        assert "device" in b.timings_ms and "rollout" in a.timings_ms
        assert b.temperature == pytest.approx(a.temperature, rel=1e-5)
        assert [m.active for m in b.modes] == [m.active for m in a.modes]
        for ma, mb in zip(a.modes, b.modes, strict=True):
            assert mb.weight == pytest.approx(ma.weight, abs=1e-4)
            assert mb.best_sample_cost == pytest.approx(ma.best_sample_cost, rel=1e-5, nan_ok=True)
        np.testing.assert_allclose(b.u_plan, a.u_plan, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(b.x_plan, a.x_plan, rtol=1e-4, atol=1e-3)
        assert b.cost == pytest.approx(a.cost, rel=1e-4)
        assert b.guard == a.guard and b.selected == a.selected
        np.testing.assert_allclose(b.rollouts, a.rollouts, rtol=1e-4, atol=1e-3)
        assert b.mode_relief == a.mode_relief
        reliefs.append(b.mode_relief)
    assert len(graph.ws._device._graphs) == (2 if cls is MultiModalMPPI else 1)
    if cls is MultiModalMPPI:  # the mode rows were rewritten on the device, in place, both ways
        assert reliefs == [False] * 3 + [True] * 4 + [False] * 2, reliefs


def test_graph_step_over_the_split_rollout(cp):
    """The split rollout (dynamics chain, then stage costs over K x T threads) inside the captured step."""
    eager = MultiModalMPPI(MPPISettings(backend="cuda", seed=3), v_ref_mps=25.0)
    split = MultiModalMPPI(MPPISettings(backend="cuda", seed=3, cuda_graph=True, cuda_rollout="split"),
                           v_ref_mps=25.0)
    assert split.ev.split and not eager.ev.split
    for _ in range(4):
        a, b = (ctl.step(ego_state(25.0), [[45.0, 0.3, 0.0, 0.0, 1.0]]) for ctl in (eager, split))
        assert not b.fallback
        assert b.cost == pytest.approx(a.cost, rel=1e-4)
        np.testing.assert_allclose(b.u_plan, a.u_plan, rtol=1e-3, atol=1e-4)


def test_graph_step_with_a_fixed_temperature(cp):
    eager, graph = _graph_pair(MultiModalMPPI, temperature_rule="fixed")
    for _ in range(3):
        a, b = (ctl.step(ego_state(25.0), [[45.0, 0.3, 0.0, 0.0, 1.0]]) for ctl in (eager, graph))
        assert b.temperature == a.temperature == 10.0
        np.testing.assert_allclose(b.u_plan, a.u_plan, rtol=1e-4, atol=1e-5)


def test_device_temperature_matches_the_host_rule(cp):
    from mmppi.device_step import DeviceStep
    from mmppi.weights import TemperatureRule

    ctl = MultiModalMPPI(MPPISettings(backend="cuda", cuda_graph=True), v_ref_mps=25.0)
    k = ctl.ws._device.k["temperature_spread"]
    assert isinstance(ctl.ws._device, DeviceStep)
    rng = np.random.default_rng(4)
    for K, frac in ((2600, 0.01), (65536, 0.01), (10, 0.5), (7, 1.0)):
        costs = rng.uniform(-50, 900, K).astype(np.float32)
        costs[:: max(K // 5, 2)] = np.nan
        costs[1] = np.inf
        rule = TemperatureRule("spread", 10.0, frac, 0.3)
        out = cp.zeros(1, cp.float32)
        k((1,), (256,), (cp.asarray(costs), np.int32(K), np.int32(rule.n_elite(K)), np.float32(10.0),
                         np.float32(0.3), out))
        assert float(out[0]) == pytest.approx(rule(costs.astype(float)), rel=1e-5), (K, frac)
    out = cp.zeros(1, cp.float32)
    k((1,), (256,), (cp.full(50, cp.nan, cp.float32), np.int32(50), np.int32(2), np.float32(7.0),
                     np.float32(0.3), out))
    assert float(out[0]) == 7.0  # no finite cost: lambda0
