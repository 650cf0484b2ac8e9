"""CasADi SX operation table: how each scalar op is written in C or CUDA, float32 or float64.

Op codes are looked up by name from CasADi's ``OP_*`` constants at emission time, so this module itself
needs no CasADi import and the table stays correct if CasADi renumbers its ops.

Semantics follow CasADi's own numeric evaluation except where noted:

- ``FMIN``/``FMAX`` are compare-and-select that *propagate* NaN (``fmin(NaN, 1)`` is NaN here, 1 in C
  and CasADi). Two reasons: C ``fmin``'s NaN rule blocks gcc's if-conversion (so the sample loop would not
  vectorize), and a controller must never silently clamp a NaN state into a valid-looking number.
- Comparisons and logic return exactly 0 or 1 in the working precision; ``AND``/``OR`` do not short-circuit
  (both sides are already computed registers, and branch-free code vectorizes).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

DIALECTS = ("c", "cuda")
DTYPES = ("float64", "float32")

#: libm functions that are called by name (``sin`` → ``sinf`` in float32). Every one has a CUDA device
#: version of the same name; the C dialect declares the float32/float64 ones SIMD-callable when glibc's
#: libmvec has a vector variant (see ``LIBMVEC``).
LIBM = (
    "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "asinh", "acosh", "atanh",
    "exp", "log", "sqrt", "pow", "fabs", "floor", "ceil", "fmod", "remainder", "copysign", "erf", "log1p",
    "expm1", "hypot",
)  # fmt: skip

#: Functions glibc 2.35+ libmvec vectorizes (x86-64), both precisions. fmod and remainder are missing, so a
#: function using them still compiles and runs correctly, only the sample loop stays scalar.
LIBMVEC = (
    "sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh", "asinh", "acosh", "atanh",
    "exp", "log", "pow", "erf", "log1p", "expm1", "hypot",
)  # fmt: skip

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


def _bool(expr: str) -> Template:
    return lambda s, a: f"(({expr.format(*a)}) ? {s.lit(1.0)} : {s.lit(0.0)})"


def _min(s: Style, a: list[str]) -> str:
    x, y = a
    return f"(({x} < {y} || {x} != {x}) ? {x} : {y})"


def _max(s: Style, a: list[str]) -> str:
    x, y = a
    return f"(({x} > {y} || {x} != {x}) ? {x} : {y})"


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
    # Non-short-circuit on purpose: both operands are plain registers, `&` keeps the code branch-free.
    "AND": (2, _bool("({0} != 0) & ({1} != 0)")),
    "OR": (2, _bool("({0} != 0) | ({1} != 0)")),
    "IF_ELSE_ZERO": (2, lambda s, a: f"(({a[0]} != 0) ? {a[1]} : {s.lit(0.0)})"),
    "FMIN": (2, _min),
    "FMAX": (2, _max),
    # C has no sign(); CasADi's is -1/0/1 and passes NaN (and the sign of zero) through.
    "SIGN": (1, lambda s, a: f"(({a[0]} < 0) ? {s.lit(-1.0)} : (({a[0]} > 0) ? {s.lit(1.0)} : {a[0]}))"),
    "FABS": (1, _call("fabs")),
    "COPYSIGN": (2, _call("copysign")),
    "FLOOR": (1, _call("floor")),
    "CEIL": (1, _call("ceil")),
    "FMOD": (2, _call("fmod")),
    "REMAINDER": (2, _call("remainder")),
    "POW": (2, _call("pow")),
    "CONSTPOW": (2, _call("pow")),
    "EXP": (1, _call("exp")),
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
ERFINV_C = """
static inline __attribute__((always_inline)) T_ mmppi_erfinvSFX_(T_ x) {
  T_ w = -LOG_((L_(1.0) - x) * (L_(1.0) + x));
  T_ wa = w - L_(2.5);
  T_ pa = L_(2.81022636e-08);
  pa = L_(3.43273939e-07) + pa * wa;  pa = L_(-3.5233877e-06) + pa * wa;
  pa = L_(-4.39150654e-06) + pa * wa; pa = L_(0.00021858087) + pa * wa;
  pa = L_(-0.00125372503) + pa * wa;  pa = L_(-0.00417768164) + pa * wa;
  pa = L_(0.246640727) + pa * wa;     pa = L_(1.50140941) + pa * wa;
  T_ wb = SQRT_(w) - L_(3.0);
  T_ pb = L_(-0.000200214257);
  pb = L_(0.000100950558) + pb * wb;  pb = L_(0.00134934322) + pb * wb;
  pb = L_(-0.00367342844) + pb * wb;  pb = L_(0.00573950773) + pb * wb;
  pb = L_(-0.0076224613) + pb * wb;   pb = L_(0.00943887047) + pb * wb;
  pb = L_(1.00167406) + pb * wb;      pb = L_(2.83297682) + pb * wb;
  T_ y = ((w < L_(5.0)) ? pa : pb) * x;
  for (int i = 0; i < NEWTON_; i++)
    y = y - (ERF_(y) - x) / (L_(1.1283791670955126) * EXP_(-y * y));
  T_ ax = FABS_(x);
  /* |x| == 1 gives +-inf, |x| > 1 and NaN give NaN, like CasADi. */
  return (ax < L_(1.0)) ? y : ((ax == L_(1.0)) ? COPYSIGN_(INFINITY, x) : NAN);
}
"""


def erfinv_helper(style: Style) -> str:
    """C source of the ``mmppi_erfinv[f]`` helper for ``style`` (C dialect only)."""
    single = style.single
    text = ERFINV_C
    for key, value in {
        "T_": style.ctype,
        "SFX_": "f" if single else "",
        "NEWTON_": "1" if single else "2",
        "LOG_": style.fn("log"),
        "SQRT_": style.fn("sqrt"),
        "ERF_": style.fn("erf"),
        "EXP_": style.fn("exp"),
        "FABS_": style.fn("fabs"),
        "COPYSIGN_": style.fn("copysign"),
    }.items():
        text = text.replace(key, value)
    # L_(v) → literal of the working precision.
    return text.replace("L_(", "(" + style.ctype + ")(") if not single else _f_literals(text)


def _f_literals(text: str) -> str:
    """Rewrite ``L_(1.5)`` markers into ``1.5f`` literals."""
    out, i = [], 0
    while (j := text.find("L_(", i)) >= 0:
        k = text.index(")", j)
        out.append(text[i:j] + "(" + text[j + 3 : k] + "f)")
        i = k + 1
    out.append(text[i:])
    return "".join(out)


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
