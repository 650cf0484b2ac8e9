"""CasADi SX operation table: how each scalar op is written in C or CUDA, float32 or float64.

Op codes are looked up by name from CasADi's ``OP_*`` constants at emission time, so this module itself
needs no CasADi import and the table stays correct if CasADi renumbers its ops.

Semantics follow CasADi's own numeric evaluation except where noted:

- ``EXP`` in the C dialect flushes results below exp(-87) (float32) or exp(-708) (float64) to 0 (see
  ``_exp``): it keeps the vectorized exp off its slow scalar path.
- ``FMIN``/``FMAX`` are compare-and-select that *propagate* NaN (``fmin(NaN, 1)`` is NaN here, 1 in C
  and CasADi). Two reasons: C ``fmin``'s NaN rule blocks gcc's if-conversion (so the sample loop would not
  vectorize), and a controller must never silently clamp a NaN state into a valid-looking number.
- Comparisons and logic return exactly 0 or 1 in the working precision; ``AND``/``OR`` do not short-circuit
  (both sides are already computed registers, and branch-free code vectorizes).
- In the C dialect every select (comparisons, ``IF_ELSE_ZERO``, ``FMIN``/``FMAX``, ``SIGN``) is a bit-mask
  helper rather than ``?:`` — same values, but gcc can vectorize it (see ``_sel``).
"""

from __future__ import annotations

import math
import string
from collections.abc import Callable
from dataclasses import dataclass

#: float32 range: largest finite value and smallest denormal.
FLT_MAX = 3.4028234663852886e38
FLT_TRUE_MIN = 1.401298464324817e-45

DIALECTS = ("c", "cuda")
DTYPES = ("float64", "float32")

#: libm functions that are called by name (``sin`` → ``sinf`` in float32). Every one has a CUDA device
#: version of the same name; the C dialect declares the float32/float64 ones SIMD-callable when glibc's
#: libmvec has a vector variant (see ``LIBMVEC``).
LIBM = (
    "sin",
    "cos",
    "tan",
    "asin",
    "acos",
    "atan",
    "atan2",
    "sinh",
    "cosh",
    "tanh",
    "asinh",
    "acosh",
    "atanh",
    "exp",
    "log",
    "sqrt",
    "pow",
    "fabs",
    "floor",
    "ceil",
    "fmod",
    "remainder",
    "copysign",
    "erf",
    "log1p",
    "expm1",
    "hypot",
)

#: Functions glibc 2.35+ libmvec vectorizes (x86-64), both precisions. fmod and remainder are missing, so a
#: function using them still compiles and runs correctly, only the sample loop stays scalar.
LIBMVEC = (
    "sin",
    "cos",
    "tan",
    "asin",
    "acos",
    "atan",
    "atan2",
    "sinh",
    "cosh",
    "tanh",
    "asinh",
    "acosh",
    "atanh",
    "exp",
    "log",
    "pow",
    "erf",
    "log1p",
    "expm1",
    "hypot",
)

#: Arity of each supported libm function (for the C declarations).
LIBM_ARITY = {name: 2 for name in ("atan2", "pow", "fmod", "remainder", "copysign", "hypot")}


@dataclass(frozen=True)
class Style:
    """Spelling of literals and functions for one dialect × precision.

    Attributes:
        dialect: ``"c"`` or ``"cuda"``.
        dtype: ``"float64"`` or ``"float32"``.
    """

    dialect: str
    dtype: str

    def __post_init__(self) -> None:
        if self.dialect not in DIALECTS:
            raise ValueError(f"dialect must be one of {DIALECTS}, got {self.dialect!r}")
        if self.dtype not in DTYPES:
            raise ValueError(f"dtype must be one of {DTYPES}, got {self.dtype!r}")

    @property
    def ctype(self) -> str:
        """C type name of the working precision."""
        return "float" if self.dtype == "float32" else "double"

    @property
    def single(self) -> bool:
        return self.dtype == "float32"

    def lit(self, value: float) -> str:
        """A literal of the working precision; ``repr`` keeps every digit, inf/nan get named constants."""
        value = float(value)
        if math.isnan(value):
            return self._special("nan")
        if self.single and value != 0.0:
            # NVRTC rejects float literals outside the float range ("floating constant is out of range"):
            # write what the conversion to float gives, a signed zero or a signed infinity.
            if abs(value) > FLT_MAX:
                value = math.copysign(math.inf, value)
            elif abs(value) < FLT_TRUE_MIN / 2:
                value = math.copysign(0.0, value)
        if math.isinf(value):
            return ("-" if value < 0 else "") + self._special("inf")
        text = repr(value)
        # A leading minus is kept inside parentheses so that `x - -1.0` never becomes `x--1.0`.
        text = text + "f" if self.single else text
        return f"({text})" if text.startswith("-") else text

    def _special(self, kind: str) -> str:
        if self.dialect == "c":
            # math.h's INFINITY/NAN are float constants; a float converts exactly to double.
            return "INFINITY" if kind == "inf" else "NAN"
        # NVRTC has no host headers, hence no INFINITY/NAN macros: build them from bit patterns.
        if self.single:
            return "__int_as_float(0x7f800000)" if kind == "inf" else "__int_as_float(0x7fc00000)"
        bits = "0x7ff0000000000000LL" if kind == "inf" else "0x7ff8000000000000LL"
        return f"__longlong_as_double({bits})"

    def fn(self, name: str) -> str:
        """Name of libm function ``name`` in this precision (``sin`` → ``sinf`` for float32)."""
        if name == "erfinv" and self.dialect == "c":
            return "mmppi_erfinvf" if self.single else "mmppi_erfinv"
        return name + "f" if self.single else name


# A template maps (style, argument expressions) to an expression string.
Template = Callable[[Style, list[str]], str]


def _call(name: str) -> Template:
    return lambda s, a: f"{s.fn(name)}({', '.join(a)})"


# In the C dialect every select is a bit-mask helper (mmppi_keep/mmppi_sel, see KEEP_C), never `?:`. A `?:`
# is a branch until gcc's if-conversion, which runs after its loop-invariant motion: a select whose
# condition depends only on parameters then stays inside the sample loop, and gcc 12 cannot vectorize a
# select on a loop-invariant condition; worse, gcc sinks a value used by one side only (libm calls included)
# into the branch, and a call in a branch stops if-conversion. Masks are plain arithmetic: invariant ones
# are hoisted, nothing is sunk, and they are exact for every value, inf and NaN included.


def _sel(s: Style, cond: str, a: str, b: str) -> str:
    if s.dialect == "cuda":
        return f"(({cond}) ? {a} : {b})"
    return f"mmppi_sel_{s.dtype[5:]}({cond}, {a}, {b})"


def _keep(s: Style, cond: str, x: str) -> str:
    if s.dialect == "cuda":
        return f"(({cond}) ? {x} : {s.lit(0.0)})"
    return f"mmppi_keep_{s.dtype[5:]}({cond}, {x})"


def _bool(expr: str) -> Template:
    return lambda s, a: _keep(s, expr.format(*a), s.lit(1.0))


def _min(s: Style, a: list[str]) -> str:
    x, y = a
    return _sel(s, f"({x} < {y}) | ({x} != {x})", x, y)


def _max(s: Style, a: list[str]) -> str:
    x, y = a
    return _sel(s, f"({x} > {y}) | ({x} != {x})", x, y)


def _sign(s: Style, a: list[str]) -> str:
    x = a[0]
    return _sel(s, f"{x} < 0", s.lit(-1.0), _sel(s, f"{x} > 0", s.lit(1.0), x))


def _if_else_zero(s: Style, a: list[str]) -> str:
    return _keep(s, f"{a[0]} != 0", a[1])


def _exp(s: Style, a: list[str]) -> str:
    if s.dialect != "c":
        return f"{s.fn('exp')}({a[0]})"
    # libmvec's vector exp hands every lane outside its fast range (|x| > ~87.3 in float32, ~708.4 in
    # float64) to the scalar libm exp, an order of magnitude slower per lane, and exp of a very negative
    # number is common (penalties like exp(-d^2)). So exp(x) for x below `lo` is taken as 0: exact where
    # the true result underflows to 0, and otherwise an absolute error below exp(lo) (1.7e-38 in float32,
    # 3.3e-308 in float64) — subnormal results are flushed, like a GPU's fast path would. NaN still gives
    # NaN. Only the low side is guarded: overflow is rare.
    lo = s.lit(-87.0 if s.single else -708.0)
    x = a[0]
    # The argument test is `>=`, not the negation of `<`: gcc would otherwise thread the outer test into the
    # argument and drop the guard. `0 * x` keeps a NaN a NaN.
    return _keep(s, f"!({x} < {lo})", f"{s.fn('exp')}({_sel(s, f'{x} >= {lo}', x, f'{s.lit(0.0)} * {x}')})")


#: Supported CasADi op name (without ``OP_``) → (arity, template). CONST/INPUT/OUTPUT are handled by the
#: emitter itself.
OPS: dict[str, tuple[int, Template]] = {
    "ASSIGN": (1, lambda s, a: a[0]),
    "ADD": (2, lambda s, a: f"{a[0]} + {a[1]}"),
    "SUB": (2, lambda s, a: f"{a[0]} - {a[1]}"),
    "MUL": (2, lambda s, a: f"{a[0]} * {a[1]}"),
    "DIV": (2, lambda s, a: f"{a[0]} / {a[1]}"),
    "NEG": (1, lambda s, a: f"-{a[0]}"),
    "SQ": (1, lambda s, a: f"{a[0]} * {a[0]}"),
    "TWICE": (1, lambda s, a: f"{s.lit(2.0)} * {a[0]}"),
    "INV": (1, lambda s, a: f"{s.lit(1.0)} / {a[0]}"),
    "LT": (2, _bool("{0} < {1}")),
    "LE": (2, _bool("{0} <= {1}")),
    "EQ": (2, _bool("{0} == {1}")),
    "NE": (2, _bool("{0} != {1}")),
    "NOT": (1, _bool("{0} == 0")),
    # `&`/`|`, not `&&`/`||`: both operands are plain registers, and no short-circuit branch is needed.
    "AND": (2, _bool("({0} != 0) & ({1} != 0)")),
    "OR": (2, _bool("({0} != 0) | ({1} != 0)")),
    "IF_ELSE_ZERO": (2, _if_else_zero),
    "FMIN": (2, _min),
    "FMAX": (2, _max),
    # C has no sign(); CasADi's is -1/0/1 and passes NaN (and the sign of zero) through.
    "SIGN": (1, _sign),
    "FABS": (1, _call("fabs")),
    "COPYSIGN": (2, _call("copysign")),
    "FLOOR": (1, _call("floor")),
    "CEIL": (1, _call("ceil")),
    "FMOD": (2, _call("fmod")),
    "REMAINDER": (2, _call("remainder")),
    "POW": (2, _call("pow")),
    "CONSTPOW": (2, _call("pow")),
    "EXP": (1, _exp),
    "LOG": (1, _call("log")),
    "SQRT": (1, _call("sqrt")),
    "SIN": (1, _call("sin")),
    "COS": (1, _call("cos")),
    "TAN": (1, _call("tan")),
    "ASIN": (1, _call("asin")),
    "ACOS": (1, _call("acos")),
    "ATAN": (1, _call("atan")),
    "ATAN2": (2, _call("atan2")),
    "SINH": (1, _call("sinh")),
    "COSH": (1, _call("cosh")),
    "TANH": (1, _call("tanh")),
    "ASINH": (1, _call("asinh")),
    "ACOSH": (1, _call("acosh")),
    "ATANH": (1, _call("atanh")),
    "ERF": (1, _call("erf")),
    "ERFINV": (1, _call("erfinv")),
    "LOG1P": (1, _call("log1p")),
    "EXPM1": (1, _call("expm1")),
    "HYPOT": (2, _call("hypot")),
}

#: C helper for ERFINV (C has none; CUDA has erfinv/erfinvf). Giles' single-precision rational
#: approximation (M. Giles, "Approximating the erfinv function", GPU Computing Gems, 2011), then Newton
#: steps on erf (two in double, one in float) to full working precision, as CasADi's own erfinv does.
#: Both branches are computed and selected so the function stays branch-free and vectorizes.
ERFINV_C = string.Template("""
static inline __attribute__((always_inline)) $T mmppi_erfinv$SFX($T x) {
  $T w = -$LOG((($T)1 - x) * (($T)1 + x));
  $T wa = w - ($T)2.5;
  $T pa = ($T)2.81022636e-08;
  pa = ($T)3.43273939e-07 + pa * wa;  pa = ($T)-3.5233877e-06 + pa * wa;
  pa = ($T)-4.39150654e-06 + pa * wa; pa = ($T)0.00021858087 + pa * wa;
  pa = ($T)-0.00125372503 + pa * wa;  pa = ($T)-0.00417768164 + pa * wa;
  pa = ($T)0.246640727 + pa * wa;     pa = ($T)1.50140941 + pa * wa;
  $T wb = $SQRT(w) - ($T)3;
  $T pb = ($T)-0.000200214257;
  pb = ($T)0.000100950558 + pb * wb;  pb = ($T)0.00134934322 + pb * wb;
  pb = ($T)-0.00367342844 + pb * wb;  pb = ($T)0.00573950773 + pb * wb;
  pb = ($T)-0.0076224613 + pb * wb;   pb = ($T)0.00943887047 + pb * wb;
  pb = ($T)1.00167406 + pb * wb;      pb = ($T)2.83297682 + pb * wb;
  $T y = mmppi_sel_$BITS(w < ($T)5, pa, pb) * x;
  for (int i = 0; i < $NEWTON; i++)
    y = y - ($ERF(y) - x) / (($T)1.1283791670955126 * $EXP(-y * y));
  $T ax = $FABS(x);
  /* |x| == 1 gives +-inf, |x| > 1 and NaN give NaN, like CasADi. Masks, not `?:`, keep the erf/exp calls
     out of a branch (see codegen.ops). */
  $T edge = (ax == ($T)1) ? $COPYSIGN(($T)INFINITY, x) : ($T)NAN;
  return mmppi_keep_$BITS(ax < ($T)1, y) + mmppi_keep_$BITS(!(ax < ($T)1), edge);
}
""")


def erfinv_helper(style: Style) -> str:
    """C source of the ``mmppi_erfinv[f]`` helper for ``style`` (C dialect only).

    Literals are written as casts of double literals, ``(float)2.5``: gcc folds them to float constants,
    so no arithmetic is done in double.
    """
    return ERFINV_C.substitute(
        T=style.ctype, SFX="f" if style.single else "", BITS=style.dtype[5:],
        NEWTON="1" if style.single else "2",
        LOG=style.fn("log"), SQRT=style.fn("sqrt"), ERF=style.fn("erf"), EXP=style.fn("exp"),
        FABS=style.fn("fabs"), COPYSIGN=style.fn("copysign"),
    )  # fmt: skip


KEEP_C = string.Template("""
/* Branch-free selects on the bit patterns (see codegen.ops: why not `?:`). keep ? x : +0 */
static inline __attribute__((always_inline)) $T mmppi_keep_$BITS(int keep, $T x) {
  $U bits;
  memcpy(&bits, &x, sizeof bits);
  bits &= ($U)0 - ($U)(keep != 0);
  memcpy(&x, &bits, sizeof bits);
  return x;
}
/* c ? a : b */
static inline __attribute__((always_inline)) $T mmppi_sel_$BITS(int c, $T a, $T b) {
  $U ba, bb, m = ($U)0 - ($U)(c != 0);
  memcpy(&ba, &a, sizeof ba);
  memcpy(&bb, &b, sizeof bb);
  ba = (ba & m) | (bb & ~m);
  memcpy(&a, &ba, sizeof ba);
  return a;
}
""")


def c_helpers(style: Style) -> str:
    """C helpers every C-dialect body may use (``mmppi_keep_32/64``, ``mmppi_sel_32/64``).

    They need string.h and stdint.h.
    """
    return KEEP_C.substitute(T=style.ctype, BITS=style.dtype[5:],
                             U="uint32_t" if style.single else "uint64_t")  # fmt: skip


def simd_declarations(style: Style) -> str:
    """C declarations that make libm functions SIMD-callable through glibc's libmvec.

    glibc declares the vector variants only under ``__FAST_MATH__``, and ``-ffast-math`` would break NaN
    semantics, so the kernel redeclares them itself. ``const`` tells gcc the calls are pure (we compile
    with ``-fno-math-errno``); with ``-fno-builtin-sin[f] -fno-builtin-cos[f]`` gcc no longer fuses
    sin and cos of one argument into ``sincos``, which has no usable vector variant.
    """
    t = style.ctype
    lines = []
    for name in LIBMVEC:
        args = ", ".join([t] * LIBM_ARITY.get(name, 1))
        lines.append(f'__attribute__((simd("notinbranch"), const, nothrow)) {t} {style.fn(name)}({args});')
    return "\n".join(lines) + "\n"
