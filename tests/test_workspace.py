"""The rollout workspace (persistent buffers of a controller) and the evaluator interface it relies on."""

import numpy as np
import pytest

from codegen import RolloutEvaluator
from mmppi.controller import MPPI, MultiModalMPPI, default_mode_weights, safety_weights
from mmppi.evaluator import rollout_evaluator
from mmppi.modes import MODES
from mmppi.sampling import SobolSampler, _Sampler
from mmppi.settings import MPPISettings
from mmppi.weights import CpuModeWeights, block_stats
from model.params import CostWeights
from model.vehicle import NX, State

SETTINGS = MPPISettings(samples=256)
OBSTACLES = np.array([[40.0, 0.0, 0.0, 0.0, 1.0], [70.0, 3.5, 0.0, 0.0, 1.0]])


def ego(speed=25.0):
    x = np.zeros(NX)
    x[State.VX] = speed
    return x


@pytest.mark.parametrize("backend", ["c", "casadi"])
def test_every_backend_is_a_rollout_evaluator(backend):
    assert isinstance(rollout_evaluator(backend, "float32", 50), RolloutEvaluator)


def test_an_object_that_is_not_an_evaluator_is_refused_by_name():
    class NotAnEvaluator:
        def __call__(self, *a, **k):
            return None

    with pytest.raises(TypeError, match="RolloutEvaluator.*backend, dtype"):
        MPPI(SETTINGS, evaluator=NotAnEvaluator())


def test_c_weights_equal_the_numpy_definition():
    rng = np.random.default_rng(4)
    counts = [300, 150, 150, 7]
    costs = rng.uniform(20.0, 900.0, sum(counts)).astype(np.float32)
    costs[[3, 310]] = [np.nan, np.inf]
    costs[600:] = np.nan  # the last block has no finite cost at all
    u = rng.normal(size=(100, sum(counts))).astype(np.float32)
    w, rho, log_eta, ess, means = CpuModeWeights("float32")(costs, counts, 12.0, u)
    start = np.cumsum([0, *counts])
    for m in range(3):
        sl = slice(start[m], start[m + 1])
        ref_w, ref_rho, ref_log_eta, ref_ess = block_stats(costs[sl].astype(float), 12.0)
        assert rho[m] == pytest.approx(ref_rho, rel=1e-12)
        assert log_eta[m] == pytest.approx(ref_log_eta, abs=1e-10)
        assert ess[m] == pytest.approx(ref_ess, rel=1e-6)
        assert np.allclose(w[sl], ref_w, atol=1e-7)
        assert np.allclose(means[m], u[:, sl].astype(float) @ ref_w, atol=1e-6)
    assert np.isinf(rho[3]) and np.isnan(ess[3]) and np.all(w[start[3]:] == 0)


def test_sobol_blocks_in_one_call_equal_one_call_per_block():
    counts = [1040, 520, 520, 520]
    one = SobolSampler(50, np.array([0.1, 2.0]), 1040, "c", seed=11)
    per_block = SobolSampler(50, np.array([0.1, 2.0]), 1040, "c", seed=11)
    assert np.array_equal(one.sample(counts), _Sampler.sample(per_block, counts))


def test_rows_keep_each_mode_cost_variant_and_take_the_step_parameters():
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=25.0)
    p, _ = ctl.task.params(ego(), OBSTACLES, v_ref_mps=17.0)
    ctl.ws.load(ego(), p, {"prior": np.ones((50, 2))})
    for i, m in enumerate(MODES):
        expected = ctl.layout.with_weights(p, default_mode_weights(CostWeights())[m]).astype(np.float32)
        assert np.array_equal(ctl.ws.p_rows[i], expected), m
    safety = ctl.layout.with_weights(p, safety_weights(CostWeights())).astype(np.float32)
    assert np.array_equal(ctl.ws.r_p_rows[ctl.ws.S], safety)
    assert np.array_equal(ctl.ws.x, ego().astype(np.float32)) and np.all(ctl.ws.means[0] == 1)


def test_a_reroll_equals_a_direct_evaluation_under_each_role():
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=25.0)
    x = ego()
    p, _ = ctl.task.params(x, OBSTACLES)
    ctl.ws.load(x, p, {})
    rng = np.random.default_rng(2)
    seqs = rng.normal(scale=[0.05, 1.0], size=(3, 50, 2))
    cost, traj, _ = ctl.ws.reroll(seqs, ["nominal", "safety", "nominal"])
    ev = ctl.ev
    for i, weights in enumerate([CostWeights(), safety_weights(CostWeights()), CostWeights()]):
        row = ctl.layout.with_weights(p, weights)[None]
        res = ev(x, seqs[i][None], np.zeros((50, 2, 1)), np.zeros(1, np.int32), row, -ctl.task.rate_limits,
                 ctl.task.rate_limits, want_traj=True)
        assert cost[i] == pytest.approx(float(res.cost[0]), rel=1e-6)
        assert np.allclose(traj[i], res.traj[:, :, 0], atol=1e-5)
    with pytest.raises(ValueError, match="more than"):
        ctl.ws.reroll(np.zeros((6, 50, 2)), ["nominal"] * 6)


def test_steps_reuse_the_same_buffers():
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=25.0)
    ws = ctl.ws
    before = [id(a) for a in (ws.eps, ws.out.cost, ws.out.u_used, ws.p_rows, ws.r_p_rows, ws.means, ws.x)]
    for _ in range(3):
        plan = ctl.step(ego(), OBSTACLES)
        assert not plan.fallback
    after = [id(a) for a in (ws.eps, ws.out.cost, ws.out.u_used, ws.p_rows, ws.r_p_rows, ws.means, ws.x)]
    assert before == after
    assert len(ws._r_buffers) == 1  # one re-roll size in a steady encounter: its buffers are reused


def test_evaluate_combines_by_the_shares_and_rerolls_each_candidate():
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=25.0)
    x = ego()
    p, obs = ctl.task.params(x, OBSTACLES)
    encounter = ctl.activation.update(x, obs, ctl.vehicle, ctl.limits)
    means = ctl.mode_means(x, obs, encounter)
    names = [m for m in MODES if m in means]
    counts = [c for c, m in zip(SETTINGS.mode_counts((True,) * 4), MODES, strict=True) if m in means]
    assert len(names) == 4
    ctl.ws.load(x, p, means)
    ev = ctl.ws.evaluate(names, counts, True, ctl.temperature_rule)
    assert ev.ok == [0, 1, 2, 3] and ev.shares.sum() == pytest.approx(1.0)
    means_h = np.stack([ev.stats[i].mean for i in ev.ok])
    assert np.allclose(ev.seqs[0], np.tensordot(ev.shares, means_h, axes=1))
    assert np.array_equal(ev.seqs[1:], means_h)
    cost, traj, _ = ctl.ws.reroll(ev.seqs[:2], ["nominal", "safety"])
    assert cost == pytest.approx([ev.nominal[0], ev.safety[1]], rel=1e-5)  # float32, other SIMD lanes
    assert np.allclose(traj[0], ev.traj[0], atol=1e-5)
    assert len(ev.plot) == len(ev.plot_blocks) == 4 * SETTINGS.plot_rollouts


def test_the_graph_step_needs_the_cuda_backend():
    ctl = MPPI(SETTINGS.replace(cuda_graph=True))  # ignored off cuda
    assert ctl.ws._device is None
    with pytest.raises(ValueError, match="graph=True needs the cuda backend"):
        rate = ctl.task.rate_limits
        type(ctl.ws)(ctl.ev, ctl.sampler, ctl.layout, {"prior": CostWeights().values()},
                     {"nominal": CostWeights().values()}, 256, 50, -rate, rate, graph=True)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_staging_parts_do_not_overlap(dtype):
    ctl = MultiModalMPPI(SETTINGS.replace(dtype=dtype), v_ref_mps=25.0)
    ws = ctl.ws
    assert ws.words.shape == (len(MODES), ctl.sampler.words_per_block) and ws.words.dtype == np.uint32
    p, _ = ctl.task.params(ego(), OBSTACLES)
    ws._words_h[:] = 0xFFFFFFFF
    ws.load(ego(), p, {m: np.full((50, 2), i + 1.0) for i, m in enumerate(MODES)})
    assert np.array_equal(ws.x, ego().astype(dtype)) and np.array_equal(ws._p_dev, p.astype(dtype))
    assert all(np.all(ws.means[i] == i + 1.0) for i in range(len(MODES)))
    assert np.all(ws.words == 0xFFFFFFFF)
    for a in (ws.x, ws.means, ws._p_dev, ws.words):
        assert a.ctypes.data % 8 == 0
