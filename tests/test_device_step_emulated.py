"""The captured-graph step (`mmppi.device_step`) on emulated CUDA, without a GPU.

A stand-in for CuPy (numpy arrays with `set`/`get`, streams whose capture records the launches and whose
graphs replay them) and numpy versions of the hand-written kernels, with the semantics their CUDA sources
state; the rollout is the real c evaluator behind a `backend = "cuda"` face. This checks the step's
orchestration -- the staging buffer, the random words, the launch order, the re-roll slots and groups, the
download layout and its unpacking, one graph per sample split -- against the eager path on the same
emulation. The CUDA kernels themselves are checked on a GPU (tests/test_mmppi_cuda.py).
"""

from __future__ import annotations

import types

import numpy as np
import pytest
from conftest import ego_state
from scipy.special import ndtri

from codegen.arrays import RolloutResult
from mmppi.controller import MPPI, MultiModalMPPI
from mmppi.evaluator import rollout_evaluator
from mmppi.settings import MPPISettings


class _State:
    recording: list | None = None
    replays = 0
    uploads = downloads = 0  # host-to-device and device-to-host copies


class FakeArray(np.ndarray):
    """A numpy array with CuPy's host-transfer methods."""

    def set(self, host, stream=None):
        _State.uploads += 1
        self[...] = host

    def get(self, stream=None, out=None, blocking=True):
        _State.downloads += 1
        if out is None:
            return np.array(self)
        out[...] = self
        return out


def _fake(a):
    return a.view(FakeArray)


class FakeStream:
    def __init__(self, non_blocking=False):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def synchronize(self):
        pass

    def begin_capture(self):
        _State.recording = []

    def end_capture(self):
        recorded, _State.recording = _State.recording, None
        return FakeGraph(recorded)


class FakeGraph:
    def __init__(self, launches):
        self.launches = launches

    def launch(self, stream=None):
        _State.replays += 1
        for f in self.launches:
            f()


def _run_or_record(f):
    if _State.recording is not None:
        _State.recording.append(f)
    else:
        f()


def _asarray(a, dtype=None):
    if not isinstance(a, FakeArray):
        _State.uploads += 1
    return _fake(np.asarray(a, dtype=dtype))


def _asnumpy(a):
    _State.downloads += 1
    return np.asarray(a)


def _fake_cupy() -> types.ModuleType:
    cp = types.ModuleType("cupy")
    cp.ndarray = FakeArray
    cp.asarray = _asarray
    cp.zeros = lambda shape, dtype=float: _fake(np.zeros(shape, dtype))
    cp.empty = lambda shape, dtype=float: _fake(np.empty(shape, dtype))
    cp.stack = lambda arrays: _fake(np.stack(arrays))
    cp.asnumpy = _asnumpy
    cp.float32, cp.nan = np.float32, np.nan
    cp.cuda = types.SimpleNamespace(Stream=FakeStream, get_current_stream=FakeStream)
    return cp


# --- the kernels, as their CUDA sources define them (grid first, then the kernel's arguments) -------------
def _sobol_normal(grid, base, n_base, dim, nu, n, shift, sigma, out, ld, col0):
    u = ((base[:, :n] ^ shift[:, None]) >> 9).astype(float) * 2.0**-23 + 2.0**-24
    out.reshape(dim, ld)[:, col0:col0 + n] = ndtri(u) * np.asarray(sigma)[np.arange(dim) % nu][:, None]


def _hash_normal(grid, seed, dim, nu, n, sigma, out, ld, col0):
    z = np.random.default_rng(int(seed[0])).standard_normal((dim, n))
    out.reshape(dim, ld)[:, col0:col0 + n] = z * np.asarray(sigma)[np.arange(dim) % nu][:, None]


def _weights(cost, start, inv_lambda, w, rho_out, ess_out, eta_out):
    for m in range(len(start) - 1):
        s, e = int(start[m]), int(start[m + 1])
        c = np.asarray(cost[s:e], float)
        ok = np.isfinite(c)
        rho = c[ok].min() if ok.any() else np.inf
        z = np.where(ok, c, rho) - rho
        with np.errstate(invalid="ignore", over="ignore"):  # as the kernel: z > 0 only (inf lambda^-1)
            wj = np.where(ok, np.where(z > 0, np.exp(-z * inv_lambda), 1.0), 0.0) if ok.any() else 0 * c
        eta = wj.sum()
        wj = wj / eta if eta > 0 else wj
        w[s:e], rho_out[m], eta_out[m] = wj, rho, eta
        ess_out[m] = 1.0 / np.sum(wj**2) if eta > 0 else np.nan


def _mode_weights(grid, cost, start, inv_lambda, w, rho, ess, eta):
    _weights(cost, start, float(inv_lambda), w, rho, ess, eta)


def _mode_weights_at(grid, cost, start, lam, w, rho, ess, eta):
    _weights(cost, start, np.float32(1.0) / np.float32(lam[0]), w, rho, ess, eta)  # 1.0f / lambda


def _weighted_means(grid, u, K, start, w, out):
    out = out.reshape(len(start) - 1, -1)
    for m in range(len(start) - 1):
        s, e = int(start[m]), int(start[m + 1])
        out[m] = np.asarray(u)[:, s:e] @ np.asarray(w[s:e])


def _fill_rows(grid, p, rows, n_p, w0, w1):
    rows[:, :w0], rows[:, w1:] = p[:w0], p[w1:]


def _zero_columns(grid, eps, dim, ld, cols):
    eps.reshape(dim, ld)[:, np.asarray(cols)] = 0


def _gather_columns(grid, src, ld_src, idx, dst, ld_dst, col0, dim):
    idx = np.asarray(idx)
    dst.reshape(dim, ld_dst)[:, col0:col0 + len(idx)] = src.reshape(dim, ld_src)[:, idx]


def _temperature_spread(grid, cost, K, n_elite, lambda0, scale, lam):
    c = np.asarray(cost, float)
    c = c[np.isfinite(c)]
    if c.size == 0:
        lam[0] = lambda0
        return
    n = min(int(n_elite), c.size)
    lam[0] = max(float(lambda0), float(scale) * (np.partition(c, n - 1)[n - 1] - c.min()))


def _shares_blend(grid, rho, eta, lam, means, M, D, S, shares, blend, r_means):
    rho, eta = np.asarray(rho, float), np.asarray(eta, float)
    ok = np.isfinite(rho) & (eta > 0)
    lo = rho[ok].min()
    with np.errstate(divide="ignore", invalid="ignore"):  # as the kernel: (r - lo) / lambda only for r > lo
        gap = np.where(rho > lo, (rho - lo) / np.float32(lam[0]), 0.0)
    la = np.where(ok, np.log(np.where(ok, eta, 1.0)) - gap, -np.inf)
    a = np.exp(la - la.max())
    shares[:] = a / a.sum()
    means = np.asarray(means).reshape(M, D)
    r = r_means.reshape(-1, D)
    use = shares > 0  # as the kernel: a block with share 0 (no finite cost) is left out, NaN mean or not
    blend[:] = shares[use] @ means[use]
    r[0], r[S] = blend, blend
    r[1:M + 1], r[S + 1:S + M + 1] = means, means


KERNELS = {f.__name__[1:]: f for f in (_sobol_normal, _hash_normal, _mode_weights, _mode_weights_at,
                                       _weighted_means, _fill_rows, _zero_columns, _gather_columns,
                                       _temperature_spread, _shares_blend)}


class FakeKernel:
    def __init__(self, name):
        self.fn = KERNELS[name]

    def __call__(self, grid, block, args, stream=None, shared_mem=0):
        _run_or_record(lambda: self.fn(grid, *args))


def _fake_load_module(source, kernel, stem, fast_math=False):
    return FakeKernel(kernel) if isinstance(kernel, str) else tuple(FakeKernel(k) for k in kernel)


class FakeCudaEvaluator:
    """The c evaluator behind a cuda face: during a capture its calls are recorded, not run."""

    backend = "cuda"

    def __init__(self, inner, cp):
        self.inner, self.xp, self.split = inner, cp, False
        self.dtype, self.horizon, self.nx, self.nu, self.np = (inner.dtype, inner.horizon, inner.nx, inner.nu,
                                                               inner.np)

    def alloc(self, *args, **kwargs):
        return self.inner.alloc(*args, **kwargs)

    def __call__(self, *args, want_u=False, want_traj=False, out=None):
        if _State.recording is None:
            return self.inner(*args, want_u=want_u, want_traj=want_traj, out=out)
        _State.recording.append(lambda: self.inner(*args, want_u=want_u, want_traj=want_traj, out=out))
        return RolloutResult(out.cost, out.u_used if want_u else None, out.traj if want_traj else None)


@pytest.fixture()
def fake_gpu(monkeypatch):
    import codegen.backend_cuda
    import mmppi.sampling

    cp = _fake_cupy()
    cupyx = types.ModuleType("cupyx")
    cupyx.empty_pinned = lambda shape, dtype=float: np.empty(shape, dtype)
    monkeypatch.setitem(__import__("sys").modules, "cupy", cp)
    monkeypatch.setitem(__import__("sys").modules, "cupyx", cupyx)
    monkeypatch.setattr(codegen.backend_cuda, "load_module", _fake_load_module)
    mmppi.sampling._cuda_kernels.cache_clear()
    _State.recording, _State.replays = None, 0
    yield FakeCudaEvaluator(rollout_evaluator("c", "float32", 50), cp)
    mmppi.sampling._cuda_kernels.cache_clear()


@pytest.mark.parametrize("cls", [MultiModalMPPI, MPPI])
def test_the_graph_step_equals_the_eager_step(fake_gpu, cls):
    eager, graph = (cls(MPPISettings(backend="cuda", cuda_graph=g, seed=3, samples=520), v_ref_mps=25.0,
                        evaluator=fake_gpu) for g in (False, True))
    assert graph.ws._device is not None and eager.ws._device is None
    far, near = [[300.0, 0.0, 0.0, 0.0, 1.0]], [[45.0, 0.3, 0.0, 0.0, 1.0]]
    for i, obstacles in enumerate([far] * 3 + [near] * 4):
        graph.u_last = eager.u_last.copy()  # the same prior: float32 rounding of the blend must not pile up
        a = eager.step(ego_state(25.0), obstacles, shift=i % 2 == 0)
        before = (_State.uploads, _State.downloads, len(graph.ws._device._graphs))
        b = graph.step(ego_state(25.0), obstacles, shift=i % 2 == 0)
        if len(graph.ws._device._graphs) == before[2]:  # a replayed step: one copy each way
            assert (_State.uploads - before[0], _State.downloads - before[1]) == (1, 1)
        assert not a.fallback and not b.fallback, (a.status, b.status)
        assert "device" in b.timings_ms and "rollout" in a.timings_ms
        assert b.temperature == pytest.approx(a.temperature, rel=1e-6)
        assert [m.active for m in b.modes] == [m.active for m in a.modes]
        for ma, mb in zip(a.modes, b.modes, strict=True):
            assert mb.weight == pytest.approx(ma.weight, abs=1e-6)
            assert mb.best_sample_cost == pytest.approx(ma.best_sample_cost, rel=1e-6, nan_ok=True)
            assert mb.ess == pytest.approx(ma.ess, rel=1e-5, nan_ok=True)
            # lambda is rounded to float32 before 1 / lambda on the device, after it on the host: the weights,
            # means and plans may differ in the last float32 digit, which a steep penalty lifts to ~1e-5
            assert mb.safety_cost == pytest.approx(ma.safety_cost, rel=1e-4, abs=1e-4, nan_ok=True)
        np.testing.assert_allclose(b.u_plan, a.u_plan, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(b.x_plan, a.x_plan, rtol=1e-5, atol=1e-4)
        assert b.cost == pytest.approx(a.cost, rel=1e-4)
        assert b.guard == a.guard and b.selected == a.selected
        np.testing.assert_array_equal(b.rollout_modes, a.rollout_modes)
        np.testing.assert_allclose(b.rollouts, a.rollouts, rtol=1e-5, atol=1e-4)
    splits = 2 if cls is MultiModalMPPI else 1
    assert len(graph.ws._device._graphs) == splits
    assert _State.replays == 7 - splits  # the first step of each split runs eagerly and is captured


def test_a_fixed_temperature_is_written_once(fake_gpu):
    settings = MPPISettings(backend="cuda", cuda_graph=True, samples=520, temperature_rule="fixed",
                            temperature=7.0)
    ctl = MultiModalMPPI(settings, v_ref_mps=25.0, evaluator=fake_gpu)
    for _ in range(3):
        plan = ctl.step(ego_state(25.0), [[45.0, 0.3, 0.0, 0.0, 1.0]])
        assert plan.temperature == 7.0 and not plan.fallback
