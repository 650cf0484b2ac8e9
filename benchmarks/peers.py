"""Peers timed in the same run as our controllers: pytorch_mppi on the same model and cost.

The peer needs our step `(x, u, k, p) -> (x_next, stage cost)` in torch. It is not written a second time by
hand (two models drift apart): `torch_step_source` translates the CasADi SX step instruction by
instruction into a straight-line torch function over a batch of samples, and the tests check it against
our step to 1e-4. Every parameter-only value stays a Python float, so a batched torch op is issued only
where a value depends on the state or input -- what a hand-written torch model does too.

The pytorch_mppi controller gets the dynamics with the stage cost carried as an extra state (pytorch_mppi
calls dynamics and running cost separately on the state after the step; carrying the cost avoids
evaluating the step twice), the same K, T, noise sigmas, input bounds and a fixed lambda.

Needs torch and pytorch-mppi (`pip install 'mmppi[peers]'`); CasADi to translate the step.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import numpy as np

#: How each CasADi op is written: (arity, template over the argument names). Only the ops the vehicle
#: step uses need to be here; any other one is an error that names it.
_TORCH_OPS: dict[str, tuple[int, str]] = {
    "ASSIGN": (1, "{0}"),
    "ADD": (2, "({0} + {1})"),
    "SUB": (2, "({0} - {1})"),
    "MUL": (2, "({0} * {1})"),
    "DIV": (2, "({0} / {1})"),
    "NEG": (1, "(-{0})"),
    "SQ": (1, "({0} * {0})"),
    "TWICE": (1, "(2.0 * {0})"),
    "INV": (1, "(1.0 / {0})"),
    "LT": (2, "_lt({0}, {1})"),
    "LE": (2, "_le({0}, {1})"),
    "EQ": (2, "_eq({0}, {1})"),
    "NE": (2, "_ne({0}, {1})"),
    "NOT": (1, "_eq({0}, 0.0)"),
    "AND": (2, "_and({0}, {1})"),
    "OR": (2, "_or({0}, {1})"),
    "IF_ELSE_ZERO": (2, "_if_else_zero({0}, {1})"),
    "FMIN": (2, "_min({0}, {1})"),
    "FMAX": (2, "_max({0}, {1})"),
    "SIGN": (1, "_f('sign', {0})"),
    "FABS": (1, "_f('abs', {0})"),
    "FLOOR": (1, "_f('floor', {0})"),
    "CEIL": (1, "_f('ceil', {0})"),
    "POW": (2, "({0} ** {1})"),
    "CONSTPOW": (2, "({0} ** {1})"),
    "EXP": (1, "_f('exp', {0})"),
    "LOG": (1, "_f('log', {0})"),
    "SQRT": (1, "_f('sqrt', {0})"),
    "SIN": (1, "_f('sin', {0})"),
    "COS": (1, "_f('cos', {0})"),
    "TAN": (1, "_f('tan', {0})"),
    "ASIN": (1, "_f('asin', {0})"),
    "ACOS": (1, "_f('acos', {0})"),
    "ATAN": (1, "_f('atan', {0})"),
    "ATAN2": (2, "_atan2({0}, {1})"),
    "SINH": (1, "_f('sinh', {0})"),
    "COSH": (1, "_f('cosh', {0})"),
    "TANH": (1, "_f('tanh', {0})"),
    "ERF": (1, "_f('erf', {0})"),
    "LOG1P": (1, "_f('log1p', {0})"),
    "EXPM1": (1, "_f('expm1', {0})"),
    "HYPOT": (2, "_hypot({0}, {1})"),
}


def torch_step_source(step_fn: Any, name: str = "torch_step") -> str:
    """Python source of `name(x, u, k, p) -> (x_next, cost)` for the SX step: x (K, nx) and u (K, nu)
    torch tensors, k an int, p a sequence of Python floats; x_next (K, nx), cost (K,)."""
    from codegen.emit import as_sx_function, op_names, signature

    fn = as_sx_function(step_fn)
    sig = signature(fn)
    names = op_names()
    code = {v: k for k, v in names.items()}
    body, outputs = [], {}
    for k in range(fn.n_instructions()):
        op, args, res = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if op == code["CONST"]:
            body.append(f"w{res[0]} = {float(fn.instruction_constant(k))!r}")
        elif op == code["INPUT"]:
            i, nz = args
            element = sig.inputs[i].dense[nz]
            source = ("x[:, {e}]", "u[:, {e}]", "float(k)", "p[{e}]")[i].format(e=element)
            body.append(f"w{res[0]} = {source}")
        elif op == code["OUTPUT"]:
            var = f"o{res[0]}_{sig.outputs[res[0]].dense[res[1]]}"  # registers are reused: copy now
            outputs[(res[0], sig.outputs[res[0]].dense[res[1]])] = var
            body.append(f"{var} = w{args[0]}")
        else:
            op_name = names.get(op, str(op))
            if op_name not in _TORCH_OPS:
                raise ValueError(f"{fn.name()}: OP_{op_name} has no torch form in benchmarks.peers")
            arity, template = _TORCH_OPS[op_name]
            body.append(f"w{res[0]} = " + template.format(*[f"w{a}" for a in args[:arity]]))
    nx = sig.outputs[0].numel
    state = ", ".join(f"_b(x, {outputs.get((0, e), '0.0')})" for e in range(nx))
    lines = [
        f"def {name}(x, u, k, p):",
        *("    " + b for b in body),
        f"    return torch.stack([{state}], dim=1), _b(x, {outputs.get((1, 0), '0.0')})",
    ]
    return "\n".join(lines) + "\n"


def _helpers(torch: Any) -> dict[str, Any]:
    """Functions the generated source calls: Python floats stay floats (math), tensors go to torch."""

    def is_t(*a: Any) -> bool:
        return any(isinstance(v, torch.Tensor) for v in a)

    def f(name: str, a: Any) -> Any:
        if is_t(a):
            return getattr(torch, name)(a)
        if name == "sign":
            return float(np.sign(a))
        if name == "abs":
            return abs(a)
        return float(getattr(math, name)(a))

    def cmp(op: Any) -> Any:
        return lambda a, b: op(a, b).to(_dtype(a, b)) if is_t(a, b) else float(op(a, b))

    def _dtype(a: Any, b: Any) -> Any:
        return a.dtype if isinstance(a, torch.Tensor) else b.dtype

    def mn(a: Any, b: Any) -> Any:
        if is_t(a, b):  # NaN-propagating, as the compiled kernels' compare-and-select
            return torch.minimum(torch.as_tensor(a), torch.as_tensor(b))
        return a if a < b or a != a else b  # noqa: PLR0124 - a != a: NaN, propagated as the kernels do

    def mx(a: Any, b: Any) -> Any:
        if is_t(a, b):
            return torch.maximum(torch.as_tensor(a), torch.as_tensor(b))
        return a if a > b or a != a else b  # noqa: PLR0124

    def if_else_zero(c: Any, x: Any) -> Any:
        if is_t(c, x):
            return torch.where(torch.as_tensor(c) != 0, x, torch.zeros_like(torch.as_tensor(x)))
        return x if c != 0 else 0.0

    def atan2(a: Any, b: Any) -> Any:
        return torch.atan2(torch.as_tensor(a), torch.as_tensor(b)) if is_t(a, b) else math.atan2(a, b)

    def hypot(a: Any, b: Any) -> Any:
        return torch.hypot(torch.as_tensor(a), torch.as_tensor(b)) if is_t(a, b) else math.hypot(a, b)

    def logic(op: Any) -> Any:
        return lambda a, b: (
            op(torch.as_tensor(a) != 0, torch.as_tensor(b) != 0).to(_dtype(a, b))
            if is_t(a, b)
            else float(op(a != 0, b != 0))
        )

    def broadcast(x: Any, v: Any) -> Any:
        """An output as a (K,) tensor (a parameter-only output is a float or a 0-d tensor)."""
        if not isinstance(v, torch.Tensor):
            return torch.full(x.shape[:1], float(v), dtype=x.dtype, device=x.device)
        return v if v.shape == x.shape[:1] else v.expand(x.shape[0]).to(x.dtype)

    import operator

    return {
        "torch": torch,
        "_f": f,
        "_lt": cmp(operator.lt),
        "_le": cmp(operator.le),
        "_eq": cmp(operator.eq),
        "_ne": cmp(operator.ne),
        "_and": logic(operator.and_),
        "_or": logic(operator.or_),
        "_min": mn,
        "_max": mx,
        "_if_else_zero": if_else_zero,
        "_atan2": atan2,
        "_hypot": hypot,
        "_b": broadcast,
    }


def torch_step(step_fn: Any) -> Any:
    """The translated step as a callable `(x (K, nx), u (K, nu), k, p) -> (x_next (K, nx), cost (K,))`."""
    import torch

    namespace = _helpers(torch)
    exec(compile(torch_step_source(step_fn), "<torch_step>", "exec"), namespace)  # noqa: S102 - our own code
    return namespace["torch_step"]


def pytorch_mppi_bench(
    device: str = "cpu", samples: int = 2600, horizon: int = 50, repeats: int = 10, warmup: int = 2
) -> dict[str, Any]:
    """Median / p99 wall time [ms] of one `MPPI.command` of pytorch_mppi on our model and cost (the bench
    problem of `mmppi.bench`: two obstacles, every mode of ours active, float32)."""
    import torch
    from pytorch_mppi import MPPI as TorchMPPI

    from mmppi.bench import BENCH_OBSTACLES, BENCH_SPEED_MPS
    from mmppi.settings import MPPISettings
    from model import build_step

    sm = build_step(n_obstacles=2)
    p = [float(v) for v in sm.default_p(obstacles=BENCH_OBSTACLES, v_ref_mps=BENCH_SPEED_MPS)]
    step = torch_step(sm.fn)
    dtype = torch.float32
    nx = sm.nx

    def dynamics(state: Any, u: Any, t: int) -> Any:  # the cost rides along as state nx
        x_next, cost = step(state[:, :nx], u, t, p)
        return torch.cat([x_next, cost[:, None]], dim=1)

    def running_cost(state: Any, u: Any, t: int) -> Any:
        return state[:, nx]

    s = MPPISettings()
    lo, hi = (torch.tensor(b, dtype=dtype, device=device) for b in sm.u_bounds())
    sigma = torch.tensor([s.sigma_steer_rate_radps, s.sigma_jerk_mps3], dtype=dtype)
    ctrl = TorchMPPI(
        dynamics,
        running_cost,
        nx + 1,
        torch.diag(sigma**2),
        num_samples=samples,
        horizon=horizon,
        device=device,
        lambda_=s.temperature,
        u_min=lo,
        u_max=hi,
        step_dependent_dynamics=True,
    )
    x0 = torch.tensor(np.r_[sm.x0_example(BENCH_SPEED_MPS), 0.0], dtype=dtype, device=device)
    times = []
    for i in range(warmup + repeats):
        if device != "cpu":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        ctrl.command(x0)
        if device != "cpu":
            torch.cuda.synchronize()
        if i >= warmup:
            times.append(1e3 * (time.perf_counter() - t0))
    return {
        "name": f"pytorch_mppi-{device}",
        "samples": samples,
        "horizon": horizon,
        "median_ms": float(np.median(times)),
        "p99_ms": float(np.percentile(times, 99)),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }


def require_peers() -> Any:
    """torch, after checking that pytorch_mppi imports too (ImportError naming the extra otherwise)."""
    try:
        import pytorch_mppi  # noqa: F401
        import torch
    except ImportError as err:
        raise ImportError(
            f"--peers needs torch and pytorch-mppi: pip install 'mmppi[peers]' ({err})"
        ) from err
    return torch


def peer_rows(
    ours: list[dict[str, Any]],
    samples: int = 2600,
    horizon: int = 50,
    repeats: int = 10,
    verbose: bool = True,
) -> list[dict[str, Any]]:
    """pytorch_mppi on the CPU and, where torch sees a GPU, on it; each row with its ratio to our MMPPI and
    MPPI steps of the same run (`ours`: `mmppi.bench.run_bench`'s results) on the matching backend."""
    torch = require_peers()
    by_name = {r["name"]: r for r in ours}
    rows = []
    for device, backend in (("cpu", "c"), ("cuda", "cuda")):
        if device == "cuda" and not torch.cuda.is_available():
            continue
        if verbose:
            logging.getLogger("mmppi").info(f"pytorch_mppi on {device}, K = {samples}, T = {horizon} ...")
        row = pytorch_mppi_bench(device, samples, horizon, repeats)
        for kind in ("mmppi", "mppi"):
            # on cuda our fastest step of the same run (eager, graph, graph over the split rollout)
            variants = ("-graph-split", "-graph", "") if backend == "cuda" else ("",)
            # a row with an error (a step that fell back) has no valid time
            timed = [by_name[n] for v in variants if (n := f"{kind}-{backend}-float32{v}-step") in by_name
                     and not by_name[n].get("error")]
            mine = min(timed, key=lambda r: r["median_ms"], default=None)
            if mine:
                row[f"ours_{kind}"] = mine["name"]
                row[f"ratio_to_{kind}"] = row["median_ms"] / mine["median_ms"]
        rows.append(row)
    return rows
