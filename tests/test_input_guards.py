"""Guards of the numeric building blocks against inputs that would give silently wrong numbers: output
buffers the kernels would fill wrongly or could not own, index arrays that wrap, temperatures at the ends
of the float range, and kernels of another model layout or another code generator."""

import json
import shutil
import sys

import numpy as np
import pytest

from mmppi.evaluator import rollout_evaluator
from mmppi.sampling import SobolSampler
from mmppi.weights import CpuModeWeights, block_stats

T = 5


def _rollout_args(ev, k=4, m=2):
    x0 = np.zeros(ev.nx)
    x0[3] = 10.0
    return (x0, np.zeros((m, T, ev.nu)), np.zeros((T, ev.nu, k)), np.arange(k) % m, np.full((m, ev.np), 0.05),
            -np.ones(ev.nu), np.ones(ev.nu))


@pytest.mark.parametrize("lam", [1e-310, 1e-50, 1.0, 1e300, np.inf])
def test_weights_at_the_ends_of_the_temperature_range(lam):
    """The best sample weighs 1 however small lambda is (0 * inf was NaN in the C kernel, and float32 costs
    turned a tiny lambda into 0 in numpy); an infinite lambda is uniform over the finite samples."""
    costs = np.array([1.0, 2.0, 5.0, np.inf])
    u = np.arange(8.0).reshape(2, 4)
    for c in (costs, costs.astype(np.float32)):
        w_np = block_stats(c, lam)[0]
        w_c = CpuModeWeights(str(c.dtype))(c, [4], lam, u.astype(c.dtype))[0]
        for w in (w_np, w_c):
            assert np.all(np.isfinite(w)) and w.sum() == pytest.approx(1.0)
            assert w[3] == 0.0
            if lam < 1e-40:
                assert w[0] == 1.0
            if lam == np.inf:
                assert np.allclose(w[:3], 1 / 3)


def test_the_sampler_refuses_an_output_it_would_fill_wrongly():
    s = SobolSampler(T, np.array([0.1, 1.0]), max_block=8)
    good = s.sample([4, 4])
    assert good.shape == (T, 2, 8) and np.all(np.isfinite(good))
    with pytest.raises(ValueError, match="C-contiguous, writeable"):
        s.sample([4, 4], out=np.empty((T, 2, 16), np.float32)[:, :, ::2])  # a strided view
    with pytest.raises(ValueError, match="C-contiguous, writeable"):
        s.sample([4, 4], out=np.asfortranarray(np.empty((T, 2, 8), np.float32)))
    frozen = np.empty((T, 2, 8), np.float32)
    frozen.setflags(write=False)
    with pytest.raises(ValueError, match="C-contiguous, writeable"):
        s.sample([4, 4], out=frozen)
    with pytest.raises(ValueError, match="integers >= 0"):
        s.sample([-2, 10])  # would write before the array's start


def test_rollout_index_and_output_guards():
    ev = rollout_evaluator("c", "float64", T)
    args = _rollout_args(ev)
    ev(*args)
    wrapped = np.array([0, 1, 2**32, 2**32 + 1], dtype=np.int64)  # was cast to 0, 1, 0, 1 and accepted
    with pytest.raises(ValueError, match="beyond int32"):
        ev(*args[:3], wrapped, *args[4:])
    out = ev.alloc(4)
    out.cost.setflags(write=False)
    with pytest.raises(ValueError, match="writeable"):
        ev(*args, out=out)


def test_a_map_output_must_be_batch_by_elements():
    ca = pytest.importorskip("casadi")
    import codegen

    x = ca.SX.sym("x", 2)
    f = ca.Function("outer", [x], [ca.vertcat(ca.horzcat(x[0], 2 * x[0], 3 * x[0]),
                                              ca.horzcat(x[1], 5 * x[1], 7 * x[1]))])
    ev = codegen.compile(f, "c", "float64")
    xin = np.array([[1.0, 10.0]])
    (ref,) = ev(xin)
    buf = np.zeros((1, 6))
    ev(xin, out=[buf])
    assert np.array_equal(buf, ref.transpose(0, 2, 1).reshape(1, 6))  # column-major elements, as CasADi
    with pytest.raises(ValueError, match=r"shape \(N, 6\)"):  # (N, nrow, ncol) was filled column-major
        ev(xin, out=[np.zeros((1, 2, 3))])


def _copy_generated(tmp_path, edit):
    from mmppi import evaluator

    src = evaluator.GENERATED_DIR / evaluator.model_name(2, 4)
    dst = tmp_path / "generated" / src.name
    shutil.copytree(src, dst)
    spec = json.loads((dst / "step.json").read_text())
    edit(spec)
    (dst / "step.json").write_text(json.dumps(spec))
    return dst.parent


def test_kernels_of_another_layout_are_refused_without_casadi(tmp_path, monkeypatch):
    from mmppi import evaluator

    folder = _copy_generated(tmp_path, lambda spec: spec["meta"]["param_blocks"].reverse())
    monkeypatch.setattr(evaluator, "GENERATED_DIR", folder)
    monkeypatch.setitem(sys.modules, "casadi", None)  # a GPU box: no CasADi to regenerate with
    with pytest.raises(ValueError, match="another model layout"):
        evaluator.committed_sources.__wrapped__(2, 4)


def test_kernels_of_another_code_generator_are_stale(tmp_path, monkeypatch):
    pytest.importorskip("casadi")
    from codegen.sources import is_stale
    from mmppi import evaluator
    from model import build_step

    fn = build_step(n_obstacles=2, n_path_segments=4).fn
    assert not is_stale(evaluator.committed_sources(2, 4), fn)  # `mmppi codegen --check` keeps them fresh
    folder = _copy_generated(tmp_path, lambda spec: spec.update(generator_sha256="an older generator"))
    monkeypatch.setattr(evaluator, "GENERATED_DIR", folder)
    with pytest.warns(UserWarning, match="code generator changed"):
        fresh = evaluator.committed_sources.__wrapped__(2, 4)
    assert not is_stale(fresh, fn)
