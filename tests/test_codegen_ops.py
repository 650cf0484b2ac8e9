"""Emitter: every supported CasADi op against CasADi itself, both precisions, C backend; CUDA to PTX.

Error metric (used throughout the codegen tests): ``err = |got - ref| / max(|ref|, floor)`` with
``floor = 1`` — relative for magnitudes above 1, absolute below, so elements that are tiny after
cancellation are not held to a relative bound they cannot meet. NaN and inf must match exactly.
"""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

ca = pytest.importorskip("casadi")

import codegen  # noqa: E402
from codegen.emit import emit_function, op_names  # noqa: E402
from codegen.kernels import map_source  # noqa: E402
from codegen.ops import OPS, Style  # noqa: E402

N = 257  # not a multiple of any vector width: exercises the SIMD epilogue


def rel_err(got: np.ndarray, ref: np.ndarray, floor: float = 1.0) -> np.ndarray:
    """Elementwise error (see module docstring); inf where NaN/inf patterns differ."""
    got, ref = np.asarray(got, dtype=np.float64), np.asarray(ref, dtype=np.float64)
    special = ~np.isfinite(ref) | ~np.isfinite(got)
    same = (np.isnan(got) & np.isnan(ref)) | (got == ref)
    with np.errstate(invalid="ignore"):
        err = np.abs(got - ref) / np.maximum(np.abs(ref), floor)
    return np.where(special, np.where(same, 0.0, np.inf), err)


def all_ops_function():
    """Function of a (8,) in (0.1, 0.9), b (8,) in (1.5, 3), c (3, 2) in (-2, 2) using every supported op."""
    a = ca.SX.sym("a", 8)
    b = ca.SX.sym("b", 8)
    c = ca.SX.sym("c", 3, 2)
    cv = ca.vec(c)
    c6, a6, b6 = cv, a[:6], b[:6]
    outs = [
        a + b, a - b, a * b, a / b, -a, a**2, 2 * a, 1 / a,
        a < b, a <= a * 1.0000001, ca.floor(c6) == ca.ceil(c6), a != b, ca.logic_not(c6 > 0),
        ca.logic_and(c6 > 0, a6 > 0.5), ca.logic_or(c6 > 0, a6 > 0.5), ca.if_else(c6 > 0, a6, b6),
        ca.fmin(a, b - 1.2), ca.fmax(a, b - 1.2), ca.fabs(c6), ca.sign(c6), ca.copysign(a6, c6),
        ca.floor(c6), ca.ceil(c6), ca.fmod(3 * c6, b6), ca.remainder(3 * c6, b6), b6**c6, b**2.5,
        ca.constpow(b, 3), ca.exp(c6), ca.log(b), ca.sqrt(b), ca.sin(c6), ca.cos(c6), ca.tan(c6 / 2),
        ca.asin(a), ca.acos(a), ca.atan(c6), ca.atan2(c6, b6 - 2), ca.sinh(c6), ca.cosh(c6), ca.tanh(c6),
        ca.asinh(c6), ca.acosh(b), ca.atanh(a - 0.5), ca.erf(c6), ca.log1p(a),
        ca.expm1(c6), ca.hypot(c6, b6), ca.exp(-b * 400),
        # Constants: full-precision, inf, nan, negative zero.
        a * 0.1234567890123456789 + 1e-300, ca.fmin(a, ca.inf), a + np.nan, ca.SX(-np.inf), ca.SX(-0.0) * a,
    ]  # fmt: skip
    # A matrix output with structural zeros, to check dense writes.
    mat = ca.SX(3, 2)
    mat[0, 0] = a[0] * c[1, 1]
    mat[2, 1] = ca.sin(c[2, 0])
    # erfinv is its own output: CasADi's erfinv is only good to ~2e-6 inside (-0.7, 0.7), so it is checked
    # against scipy instead.
    e = ca.erfinv(2 * a - 1)
    return ca.Function("all_ops", [a, b, c], [ca.vertcat(*outs), mat, e], ["a", "b", "c"], ["y", "m", "e"])


def random_inputs(rng, n: int = N):
    a = rng.uniform(0.1, 0.9, (n, 8))
    b = rng.uniform(1.5, 3.0, (n, 8))
    c = rng.uniform(-2.0, 2.0, (n, 3, 2))
    c[: n // 8, 0, 0] = 0.0  # sign(0), if_else on an exact zero
    return a, b, c


@pytest.fixture(scope="module")
def all_ops():
    return all_ops_function()


def test_all_ops_covers_every_supported_op(all_ops):
    names = op_names()
    used = {names[all_ops.instruction_id(k)] for k in range(all_ops.n_instructions())}
    # ASSIGN is not produced by CasADi's SX simplifier from user expressions; it is checked directly below.
    missing = set(OPS) - used - {"ASSIGN"}
    assert not missing, f"all-ops function does not exercise {sorted(missing)}"
    assert OPS["ASSIGN"][1](Style("c", "float32"), ["w3"]) == "w3"


@pytest.mark.parametrize("dtype, tol", [("float64", 1e-12), ("float32", 1e-5)])
def test_all_ops_match_casadi(all_ops, rng, dtype, tol):
    a, b, c = random_inputs(rng)
    if dtype == "float32":
        # Compare against CasADi on the exactly-representable float32 inputs.
        a, b, c = (x.astype(np.float32).astype(np.float64) for x in (a, b, c))
    ref = codegen.compile(all_ops, backend="casadi")(a, b, c)
    got = codegen.compile(all_ops, backend="c", dtype=dtype)(a, b, c)
    assert got[0].shape == (N, all_ops.size1_out(0)) and got[1].shape == (N, 3, 2)
    assert got[0].dtype == np.dtype(dtype)
    from scipy.special import erfinv

    ref = (ref[0], ref[1], erfinv(2 * a - 1))
    for g, r in zip(got, ref, strict=True):
        err = rel_err(g, r)
        worst = np.unravel_index(np.argmax(err), err.shape)
        assert err.max() <= tol, (
            f"{dtype}: worst error {err.max():.3g} at {worst}: got {g[worst]}, ref {r[worst]}"
        )


def test_casadi_map_matches_direct_call(all_ops, rng):
    a, b, c = random_inputs(rng, 3)
    y, m, _ = codegen.compile(all_ops, backend="casadi")(a, b, c)
    for j in range(3):
        yj, mj, _ = all_ops(a[j], b[j], c[j])
        assert np.array_equal(np.asarray(yj).ravel(), y[j], equal_nan=True)
        assert np.array_equal(np.asarray(mj), m[j])


def test_float32_source_has_no_double_promotion(all_ops):
    src = emit_function(all_ops, "f", Style("c", "float32"))
    assert "double" not in src
    for fn in ("sin(", "atan2(", "exp(", "pow(", "erf("):
        assert f" {fn}" not in src and f"({fn}" not in src, f"double {fn} in float32 source"
    # every floating literal carries the f suffix
    import re

    body = src.split("{", 1)[1]
    literals = re.findall(r"(?<![\w.])(\d+\.\d*(?:e[-+]?\d+)?|\d+e[-+]?\d+)(?![\w.])", body)
    assert not literals, f"unsuffixed literals {literals[:5]}"


def test_constants_keep_full_precision():
    x = ca.SX.sym("x")
    f = ca.Function("k", [x], [x * 0.1234567890123456789 + 3.141592653589793])
    src = emit_function(f, "k", Style("c", "float64"))
    assert repr(0.1234567890123456789) in src and repr(3.141592653589793) in src


def test_mx_function_is_expanded(rng):
    x = ca.MX.sym("x", 3)
    f = ca.Function("mx", [x], [ca.sin(x) * ca.dot(x, x)])
    xs = rng.normal(size=(5, 3))
    (got,) = codegen.compile(f, backend="c")(xs)
    ref = np.sin(xs) * np.sum(xs**2, axis=1, keepdims=True)
    np.testing.assert_allclose(got, ref, rtol=1e-13)


def test_call_op_is_rejected_by_name():
    x = ca.SX.sym("x")
    g = ca.Function("g", [x], [ca.sin(x)], {"never_inline": True})
    h = ca.Function("h", [x], [2 * g(x)])
    with pytest.raises(codegen.UnsupportedOpError, match="OP_CALL"):
        codegen.compile(h, backend="c")


def test_unknown_op_error_names_it(monkeypatch):
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [ca.erf(x)])
    monkeypatch.delitem(OPS, "ERF")
    with pytest.raises(codegen.UnsupportedOpError, match="OP_ERF"):
        emit_function(f, "f", Style("c", "float64"))


def test_map_bad_shapes_and_dtypes(all_ops, rng):
    ev = codegen.compile(all_ops, backend="c")
    a, b, c = random_inputs(rng, 4)
    with pytest.raises(ValueError, match=r"a: expected shape \(N, 8\)"):
        ev(a[:, :7], b, c)
    with pytest.raises(ValueError, match=r"c: expected shape \(N, 3, 2\)"):
        ev(a, b, c[:, :, :1])
    with pytest.raises(ValueError, match="floating-point"):
        ev(a.astype(int), b, c)
    with pytest.raises(ValueError, match="expected 3 inputs"):
        ev(a, b)
    # flattened column-major input is accepted and equal
    y1 = ev(a, b, c)[0]
    y2 = ev(a, b, c.transpose(0, 2, 1).reshape(4, 6))[0]
    assert np.array_equal(y1, y2, equal_nan=True)


def test_map_out_buffers_are_fully_written(all_ops, rng):
    ev = codegen.compile(all_ops, backend="c", dtype="float32")
    a, b, c = random_inputs(rng, 9)
    out = [np.full((9, io.numel), 12345.0, dtype=np.float32) for io in ev.signature.outputs]
    y, m, _ = ev(a, b, c, out=out)
    assert np.shares_memory(y, out[0])
    assert not np.any(out[0] == 12345.0) and not np.any(out[1] == 12345.0)
    assert np.all(m[:, 1, 0] == 0) and np.all(m[:, 0, 1] == 0)  # structural zeros written as 0


NVCC = shutil.which("nvcc")


@pytest.mark.skipif(NVCC is None, reason="nvcc not installed")
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_all_ops_cuda_source_compiles_to_ptx(all_ops, tmp_path, dtype):
    src, _ = map_source(all_ops, Style("cuda", dtype))
    assert "#include" not in src  # NVRTC has no host headers
    nvcc_ptx(src, tmp_path / f"all_ops_{dtype}.cu")


def nvcc_ptx(source: str, path) -> str:
    """Compile CUDA ``source`` (written to ``path``) to sm_90 PTX with nvcc; fail with its message."""
    path.write_text(source)
    ptx = path.with_suffix(".ptx")
    proc = subprocess.run(
        [NVCC, "-ptx", "-arch=sm_90", str(path), "-o", str(ptx)], capture_output=True, text=True
    )
    assert proc.returncode == 0, f"nvcc failed on {path}:\n{proc.stderr}"
    return ptx.read_text()


def test_float32_literals_outside_the_float_range():
    """NVRTC rejects out-of-range float literals: they are written as the float conversion gives them."""
    from codegen.ops import Style

    s = Style("cuda", "float32")
    assert s.lit(1e-300) == "0.0f" and s.lit(-1e-300) == "(-0.0f)"
    assert s.lit(1e300) == s.lit(float("inf")) and s.lit(1e-40) == "1e-40f"
    assert Style("c", "float64").lit(1e-300) == "1e-300"
