"""Build cache, concurrent builds, compiler errors, and sources saved and loaded without CasADi."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import codegen
from codegen import build

ca = pytest.importorskip("casadi")

from conftest import toy_x0  # noqa: E402
from test_codegen_rollout import T, rollout_inputs  # noqa: E402


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh, empty build cache for one test."""
    monkeypatch.setenv("MMPPI_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_cache_is_keyed_by_source_and_reused(cache):
    a = build.build_shared_library("int f(void) { return 1; }\n", "t")
    b = build.build_shared_library("int f(void) { return 1; }\n", "t")
    c = build.build_shared_library("int f(void) { return 2; }\n", "t")
    assert a == b != c and a.parent == cache
    assert not list(cache.glob("*.tmp"))
    mtime = a.stat().st_mtime_ns
    build.build_shared_library("int f(void) { return 1; }\n", "t")
    assert a.stat().st_mtime_ns == mtime  # not rebuilt


CHILD = textwrap.dedent(
    """
    import sys, time
    import casadi as ca
    import numpy as np
    import codegen
    x = ca.SX.sym("x", 4)
    f = ca.Function("race", [x], [ca.sin(x) * ca.exp(-x) + ca.atan2(x, 2.0)])
    time.sleep(max(0.0, float(sys.argv[1]) - time.time()))
    ev = codegen.compile(f, backend="c")
    (y,) = ev(np.linspace(0, 1, 12).reshape(3, 4))
    print(repr(y.sum()), ev.library)
    """
)


def test_two_processes_compiling_the_same_kernel_both_succeed(cache):
    env = {**os.environ, "MMPPI_CACHE_DIR": str(cache)}
    start = time.time() + 2.0  # both children start compiling at the same moment
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", CHILD, str(start)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (_out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
    assert outs[0][0] == outs[1][0]
    assert len(list(cache.glob("race_map_float64_*.so"))) == 1
    assert not list(cache.glob("*.tmp"))


def test_compile_error_shows_message_and_path(cache):
    with pytest.raises(codegen.CompileError) as info:
        build.build_shared_library("int f(void) { return undefined_thing; }\n", "broken")
    msg = str(info.value)
    assert "undefined_thing" in msg and str(cache) in msg and "broken_" in msg
    path = next(cache.glob("broken_*.c"))
    assert "undefined_thing" in path.read_text()
    assert not list(cache.glob("*.so"))


def test_missing_compiler_suggests_casadi_backend(cache, monkeypatch):
    monkeypatch.setenv("CC", "no-such-compiler-mmppi")
    x = ca.SX.sym("x")
    with pytest.raises(codegen.CompilerNotFoundError, match="backend='casadi'"):
        codegen.compile(ca.Function("f", [x], [x]), backend="c")


def test_unknown_backend_and_dtype():
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [x])
    with pytest.raises(ValueError, match="backend must be one of"):
        codegen.compile(f, backend="fortran")
    with pytest.raises(ValueError, match="dtype must be one of"):
        codegen.compile(f, dtype="float16")


def test_cuda_backend_without_cupy_or_gpu_is_a_clear_error():
    try:
        import cupy

        if cupy.cuda.runtime.getDeviceCount() > 0:
            pytest.skip("a GPU is present")
    except Exception:
        pass
    x = ca.SX.sym("x")
    with pytest.raises(codegen.CudaUnavailableError, match="backend='c'"):
        codegen.compile(ca.Function("f", [x], [x]), backend="cuda")


LOADER = textwrap.dedent(
    """
    import sys
    sys.modules["casadi"] = None  # any CasADi import now fails
    import numpy as np
    import codegen
    data = np.load(sys.argv[2])
    ev = codegen.load_rollout(sys.argv[1], backend="c", dtype="float64", horizon=int(data["T"]))
    res = ev(data["x0"], data["u_mean"], data["eps"], data["group"], data["p"], data["lo"], data["hi"])
    np.save(sys.argv[3], res.cost)
    """
)


def test_sources_roundtrip_and_load_without_casadi(toy_step, rng, tmp_path, cache):
    sources = codegen.generate_rollout_sources(toy_step, meta={"note": "toy"})
    spec = sources.spec
    assert (spec["nx"], spec["nu"], spec["np"]) == (9, 2, 60)
    assert set(spec["sources"]) == {"c-float32", "c-float64", "cuda-float32", "cuda-float64"}
    out = tmp_path / "kernels"
    sources.write(out)
    assert sources.stale_files(out) == []
    loaded = codegen.read_rollout_sources(out)
    assert loaded.sources == sources.sources and loaded.spec == spec

    x0, u_mean, eps, group, p, lo, hi = rollout_inputs(rng, k=33)
    np.savez(tmp_path / "in.npz", T=T, x0=x0, u_mean=u_mean, eps=eps, group=group, p=p, lo=lo, hi=hi)
    proc = subprocess.run([sys.executable, "-c", LOADER, str(out), str(tmp_path / "in.npz"),
                           str(tmp_path / "cost.npy")], capture_output=True, text=True)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    ref = codegen.compile_rollout(toy_step, T, backend="c", dtype="float64")(
        x0, u_mean, eps, group, p, lo, hi
    )
    assert np.array_equal(np.load(tmp_path / "cost.npy"), ref.cost)

    # Edited or stale files are detected.
    c_file = out / spec["sources"]["c-float32"]["file"]
    c_file.write_text(c_file.read_text() + "\n/* edited */\n")
    assert sources.stale_files(out) == [c_file.name]
    with pytest.raises(ValueError, match="do not match the spec"):
        codegen.load_rollout(out, backend="c", dtype="float32", horizon=T)


def test_import_codegen_does_not_import_casadi():
    code = "import sys, codegen; assert 'casadi' not in sys.modules, 'casadi imported'"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_toy_x0_shape():
    assert toy_x0().shape == (9,)
