"""Compile CasADi functions to one C shared library and load them back as CasADi ``external`` functions.

For callers that stay inside CasADi (an NLP solver that calls small functions thousands of times): the
functions' own C code (``casadi.CodeGenerator``) is compiled with gcc into the content-addressed build cache
of `codegen.build` (same manifest checks, locking and fallback dir), then ``casadi.external`` loads each
function by name. The result evaluates exactly what the SX/MX function does, without CasADi's virtual
machine. Generic: knows nothing about the functions it compiles.

Derivatives are not generated here: compile the derivative functions you need as functions of their own
(``casadi.jacobian``, ``casadi.hessian``, ...); the loaded externals have no derivatives of their own.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from codegen.build import build_shared_library

#: gcc flags for CasADi-generated code: -O2 (-O3 adds compile time, not speed, on this scalar code), no
#: -ffast-math (NaN and inf must propagate as in CasADi's own evaluation).
EXTERNAL_C_FLAGS = ("-O2", "-march=native", "-fPIC", "-shared", "-fno-math-errno", "-fno-trapping-math")


def external_source(functions: Sequence[Any]) -> str:
    """The C translation unit of CasADi's code generator for ``functions`` (names must be unique)."""
    import casadi as ca

    names = [f.name() for f in functions]
    if len(set(names)) != len(names):
        raise ValueError(f"function names must be unique, got {names}")
    gen = ca.CodeGenerator("external.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    return gen.dump()


def compile_external(functions: Sequence[Any], stem: str,
                     flags: tuple[str, ...] = EXTERNAL_C_FLAGS) -> dict[str, Any]:
    """Compile ``functions`` (CasADi ``Function`` objects) into one cached library; {name: external}.

    Raises `codegen.CompilerNotFoundError` without a C compiler and `codegen.CompileError` when gcc fails.
    """
    import casadi as ca

    lib = build_shared_library(external_source(functions), stem, flags)
    return {f.name(): ca.external(f.name(), str(lib)) for f in functions}


__all__ = ["EXTERNAL_C_FLAGS", "compile_external", "external_source"]
