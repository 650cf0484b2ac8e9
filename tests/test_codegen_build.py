"""Build cache, concurrent builds, compiler errors, and sources saved and loaded without CasADi."""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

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


ADD = "int add(int a, int b) { return a + b; }\n"


def call_add(lib: Path, a: int, b: int) -> int:
    """Load ``lib`` with ctypes and call its ``int add(int, int)``."""
    add = ctypes.CDLL(str(lib)).add
    add.argtypes = (ctypes.c_int, ctypes.c_int)
    add.restype = ctypes.c_int
    return add(a, b)


def manifest_of(lib: Path) -> Path:
    return lib.with_suffix(".json")


def test_cache_entry_has_a_matching_manifest_and_hits_are_verified_once(cache):
    lib = build.build_shared_library(ADD, "add")
    manifest = json.loads(manifest_of(lib).read_text())
    data = lib.read_bytes()
    assert manifest["size"] == len(data) and manifest["sha256"] == hashlib.sha256(data).hexdigest()
    assert lib.stem.endswith("_" + manifest["key"]) and str(lib.with_suffix(".c")) in manifest["command"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert build.build_shared_library(ADD, "add") == lib  # the first hit hashes the file
        info = build._entry_verified.cache_info()
        assert build.build_shared_library(ADD, "add") == lib
        assert build.build_shared_library(ADD, "add") == lib
    after = build._entry_verified.cache_info()
    assert (after.misses, after.hits) == (info.misses, info.hits + 2)  # later hits are not re-hashed


def test_truncated_library_is_rebuilt_with_a_warning_and_loads(cache):
    lib = build.build_shared_library(ADD, "add")
    size = lib.stat().st_size
    with open(lib, "r+b") as f:
        f.truncate(size // 3)  # loading this would SIGBUS the process
    with pytest.warns(RuntimeWarning, match="corrupt.*rebuilding"):
        again = build.build_shared_library(ADD, "add")
    assert again == lib and lib.stat().st_size == size
    assert call_add(lib, 2, 3) == 5


def test_library_without_manifest_is_rebuilt_not_loaded(cache):
    lib = build.build_shared_library(ADD, "add")
    manifest_of(lib).unlink(missing_ok=True)  # as left by a version without manifests
    inode = lib.stat().st_ino
    with pytest.warns(RuntimeWarning, match="corrupt.*rebuilding"):
        assert build.build_shared_library(ADD, "add") == lib
    assert lib.stat().st_ino != inode and manifest_of(lib).exists()
    assert call_add(lib, 40, 2) == 42


def test_manifest_with_wrong_sha_triggers_a_rebuild(cache):
    lib = build.build_shared_library(ADD, "add")
    path = manifest_of(lib)
    manifest = json.loads(path.read_text()) if path.exists() else {}
    path.write_text(json.dumps({**manifest, "sha256": "0" * 64}))
    inode = lib.stat().st_ino
    with pytest.warns(RuntimeWarning, match="corrupt.*rebuilding"):
        assert build.build_shared_library(ADD, "add") == lib
    assert lib.stat().st_ino != inode
    assert json.loads(path.read_text())["sha256"] == hashlib.sha256(lib.read_bytes()).hexdigest()
    assert call_add(lib, -1, 1) == 0


@pytest.mark.parametrize("how", ["below_a_file", "refuses_writes"])
def test_unwritable_cache_dir_falls_back_to_a_private_temporary_dir(how, tmp_path, monkeypatch):
    # Both ways work as root too, where a chmod 0o555 dir would still be writable.
    if how == "below_a_file":
        (tmp_path / "file").write_text("")
        configured = tmp_path / "file" / "cache"  # cannot be created
    else:
        configured = tmp_path / "read-only"
        configured.mkdir()
        real_mkstemp = tempfile.mkstemp

        def mkstemp(*args, dir=None, **kwargs):
            if dir is not None and Path(dir) == configured:
                raise PermissionError(13, "Permission denied", str(dir))
            return real_mkstemp(*args, dir=dir, **kwargs)

        monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    monkeypatch.setenv("MMPPI_CACHE_DIR", str(configured))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the fallback is made inside tmp_path
    monkeypatch.setattr(build, "_fallback_dirs", {}, raising=False)
    with pytest.warns(RuntimeWarning, match="not writable") as record:
        lib = build.build_shared_library(ADD, "add")
    fallback = lib.parent
    assert fallback.name.startswith("mmppi-cache-") and fallback.parent == tmp_path
    messages = [str(w.message) for w in record if "not writable" in str(w.message)]
    assert len(messages) == 1 and str(configured) in messages[0] and str(fallback) in messages[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # warned once; later builds go to the fallback silently
        assert build.cache_dir() == fallback
        assert build.build_shared_library("int one(void) { return 1; }\n", "one").parent == fallback
    assert call_add(lib, 2, 2) == 4
    assert not configured.exists() or not any(configured.iterdir())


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


def test_sources_record_their_function_and_tell_when_it_changed(toy_step):
    import casadi as ca

    from codegen.sources import is_stale

    sources = codegen.generate_rollout_sources(toy_step)
    assert not is_stale(sources, toy_step)
    x, u, k, p = (ca.SX.sym(n, toy_step.size1_in(i)) for i, n in enumerate(("x", "u", "k", "p")))
    x_next, cost = toy_step(x, u, k, p)
    changed = ca.Function(toy_step.name(), [x, u, k, p], [x_next, 1.01 * cost])  # one constant differs
    assert is_stale(sources, changed)
