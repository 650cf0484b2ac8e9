"""Emit a CasADi SX ``Function`` as one straight-line C or CUDA function.

The emitted function has one register variable per CasADi work slot (``fn.sz_w()`` of them) and reads and
writes its arguments through strided pointers, so the same body serves an array-of-structures caller
(stride 1, one sample per call) and a structure-of-arrays caller (stride = block size, the sample loop
vectorized around the inlined call)::

    void NAME(const T* in0, int s_in0, ..., T* out0, int s_out0, ...)

Element ``e`` (column-major dense index of input ``i``) is read from ``in_i[e * s_in_i]``; every output
element, structural zeros included, is written to ``out_i[e * s_out_i]``. All outputs are written at the
very end, after every input has been read, so an output may alias an input (an in-place state update).

CasADi is imported lazily here: only emission needs it, not running generated code.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from codegen.ops import OPS, Style


class UnsupportedOpError(ValueError):
    """The function contains an operation the emitter cannot write (the message names it)."""


@dataclass(frozen=True)
class IO:
    """One input or output of a function, as the evaluators see it.

    Attributes:
        name: CasADi's name of the argument.
        nrow, ncol: matrix size; elements are stored column-major (CasADi's order).
        dense: column-major dense index of each structural nonzero, in nonzero order.
    """

    name: str
    nrow: int
    ncol: int
    dense: tuple[int, ...]

    @property
    def numel(self) -> int:
        return self.nrow * self.ncol

    @property
    def shape(self) -> tuple[int, ...]:
        """Per-sample array shape: ``(nrow,)`` for a column vector, else ``(nrow, ncol)``."""
        return (self.nrow,) if self.ncol == 1 else (self.nrow, self.ncol)


@dataclass(frozen=True)
class Signature:
    """Name, inputs and outputs of a function; JSON-serialisable through ``to_json``/``from_json``."""

    name: str
    inputs: tuple[IO, ...]
    outputs: tuple[IO, ...]

    def to_json(self) -> dict[str, Any]:
        def io(x: IO) -> dict[str, Any]:
            return {**asdict(x), "dense": list(x.dense)}

        return {
            "name": self.name,
            "inputs": [io(i) for i in self.inputs],
            "outputs": [io(o) for o in self.outputs],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Signature:
        def io(d: dict[str, Any]) -> IO:
            return IO(d["name"], int(d["nrow"]), int(d["ncol"]), tuple(int(e) for e in d["dense"]))

        return cls(data["name"], tuple(io(d) for d in data["inputs"]), tuple(io(d) for d in data["outputs"]))


def as_sx_function(fn: Any) -> Any:
    """Return ``fn`` as an SX function: MX functions are expanded; free symbols are an error."""
    import casadi as ca

    if not isinstance(fn, ca.Function):
        raise TypeError(f"expected a casadi.Function, got {type(fn).__name__}")
    if not fn.is_a("SXFunction"):
        try:
            fn = fn.expand()
        except RuntimeError as err:
            raise UnsupportedOpError(f"cannot expand {fn.name()!r} to an SX function: {err}") from err
    if fn.has_free():
        raise ValueError(f"function {fn.name()!r} has free symbols {fn.get_free()}; make them inputs")
    return fn


def signature(fn: Any) -> Signature:
    """Signature of CasADi function ``fn``."""

    def io(name: str, sp: Any) -> IO:
        return IO(name, sp.size1(), sp.size2(), tuple(int(e) for e in sp.find()))

    return Signature(
        fn.name(),
        tuple(io(fn.name_in(i), fn.sparsity_in(i)) for i in range(fn.n_in())),
        tuple(io(fn.name_out(i), fn.sparsity_out(i)) for i in range(fn.n_out())),
    )


def op_names() -> dict[int, str]:
    """CasADi op code → name without the ``OP_`` prefix, from this CasADi's own constants."""
    import casadi as ca

    return {getattr(ca, n): n[3:] for n in dir(ca) if n.startswith("OP_") and isinstance(getattr(ca, n), int)}


def emit_function(fn: Any, name: str, style: Style) -> str:
    """Source of one straight-line function computing ``fn`` (see the module docstring for its form).

    Args:
        fn: a ``casadi.Function`` (SX, or MX that ``expand()`` turns into SX).
        name: C identifier of the emitted function.
        style: dialect (``c``/``cuda``) and precision (``float64``/``float32``).

    Raises:
        UnsupportedOpError: an op has no C/CUDA form (e.g. ``OP_CALL``); the message names it.
    """
    fn = as_sx_function(fn)
    sig = signature(fn)
    names = op_names()
    code = {v: k for k, v in names.items()}
    t = style.ctype
    body: list[str] = []
    out_var: dict[tuple[int, int], str] = {}
    for k in range(fn.n_instructions()):
        op = fn.instruction_id(k)
        args = fn.instruction_input(k)
        res = fn.instruction_output(k)
        if op == code["CONST"]:
            body.append(f"w{res[0]} = {style.lit(fn.instruction_constant(k))};")
        elif op == code["INPUT"]:
            i, nz = args
            body.append(f"w{res[0]} = in{i}[{sig.inputs[i].dense[nz]} * s_in{i}];")
        elif op == code["OUTPUT"]:
            i, nz = res
            var = f"o{i}_{nz}"
            out_var[(i, nz)] = var
            body.append(f"{var} = w{args[0]};")
        else:
            op_name = names.get(op, f"<unknown op code {op}>")
            if op_name not in OPS:
                hint = ""
                if op_name == "CALL":
                    hint = " (a call to another Function: inline it or build the step as SX)"
                raise UnsupportedOpError(f"{fn.name()}: unsupported CasADi operation OP_{op_name}{hint}")
            arity, template = OPS[op_name]
            body.append(f"w{res[0]} = {template(style, [f'w{a}' for a in args[:arity]])};")

    # Outputs are written last so that an output may alias an input.
    writes = []
    for i, o in enumerate(sig.outputs):
        nz_of = {d: nz for nz, d in enumerate(o.dense)}
        for e in range(o.numel):
            nz = nz_of.get(e)
            value = out_var.get((i, nz), style.lit(0.0)) if nz is not None else style.lit(0.0)
            writes.append(f"out{i}[{e} * s_out{i}] = {value};")

    params = [f"const {t}* in{i}, const int s_in{i}" for i in range(len(sig.inputs))]
    params += [f"{t}* out{i}, const int s_out{i}" for i in range(len(sig.outputs))]
    qual = "__device__ __forceinline__"
    if style.dialect == "c":
        qual = "static inline __attribute__((always_inline))"
    decls = []
    if fn.sz_w():
        decls.append(f"{t} " + ", ".join(f"w{j}" for j in range(fn.sz_w())) + ";")
    if out_var:
        decls.append(f"{t} " + ", ".join(out_var.values()) + ";")
    lines = [
        f"/* {sig.name}: {fn.n_instructions()} instructions, {fn.sz_w()} work registers */",
        f"{qual} void {name}({', '.join(params)}) {{",
    ]
    lines += ["  " + s for s in decls + body + writes]
    lines.append("}")
    return "\n".join(lines) + "\n"


def uses_erfinv(fn: Any) -> bool:
    """Whether ``fn`` (SX) contains ``OP_ERFINV`` (the C dialect then needs a helper)."""
    import casadi as ca

    return any(fn.instruction_id(k) == ca.OP_ERFINV for k in range(fn.n_instructions()))
