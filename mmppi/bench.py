"""`mmppi bench`: rollout timings on every backend (CasADi reference in the same run) and full control steps.

Workload (both parts): the real `step` with the full cost and two active obstacles, K = 2600 samples,
T = 50, four parameter groups (the four modes' weight vectors), perturbations of the controller's default
standard deviations. Timing: medians and p99 of `repeats` calls after warm-up (`codegen.bench`).

* rollout: `c-float32`, `c-float64`, `casadi-map-serial`, `casadi-map-thread`, `casadi-codegen-c`,
  `cuda-float32` and `cuda-float32-split` (the dynamics chain, then the stage costs over K x T threads;
  with CuPy and a GPU; CUDA events, and host wall time);
* controller steps: `mmppi-<backend>-step`, `mppi-<backend>-step` — one whole `step()` (sampling,
  rollouts of all modes, weights, re-rolls, combination) from a state where all four modes are active,
  host wall time after the device is synchronised; on cuda both the eager launches and the captured-graph
  step (`-graph`, `mmppi.device_step`);
* NLP solves (`nlp_bench`): IPOPT with generated and with CasADi derivatives, and one SQP-RTI step, cold
  and warm, with iterations and time per iteration.
"""

from __future__ import annotations

import logging
import os
import platform
import subprocess
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("mmppi")  # progress on stderr (the CLI's -v/-q); the table on stdout

#: A state and two obstacles that make every mode active (TCPA 1.8 s).
BENCH_SPEED_MPS = 25.0
BENCH_OBSTACLES = ((45.0, 0.0, 0.0, 0.0, 1.0), (75.0, 3.5, 0.0, 0.0, 1.0))


def _rollout_inputs(horizon: int) -> dict[str, Any]:
    from mmppi.controller import default_mode_weights
    from mmppi.settings import MPPISettings
    from model import CostWeights, build_step

    sm = build_step(n_obstacles=2)
    p = sm.default_p(obstacles=BENCH_OBSTACLES, v_ref_mps=BENCH_SPEED_MPS)
    rows = np.stack([sm.layout.with_weights(p, w) for w in default_mode_weights(CostWeights()).values()])
    u_lo, u_hi = sm.u_bounds()
    s = MPPISettings()
    return {"step_fn": sm.fn, "horizon": horizon, "x0": sm.x0_example(BENCH_SPEED_MPS),
            "u_mean": np.zeros((len(rows), horizon, sm.nu)), "p": rows, "u_lo": u_lo, "u_hi": u_hi,
            "eps_sigma": np.array([s.sigma_steer_rate_radps, s.sigma_jerk_mps3])}


def machine_info() -> dict[str, Any]:
    """CPU model, core count, platform, compiler and library versions, GPU name if any."""
    cpu = platform.processor()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    info: dict[str, Any] = {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
                            "python": platform.python_version(), "numpy": np.__version__}
    try:
        import casadi

        info["casadi"] = casadi.__version__
    except ImportError:
        pass
    try:
        out = subprocess.run([os.environ.get("CC", "gcc"), "--version"], capture_output=True, text=True)
        info["cc"] = out.stdout.splitlines()[0]
    except (OSError, IndexError):
        pass
    gpu = gpu_name()
    if gpu:
        info["gpu"] = gpu
    return info


def gpu_name() -> str | None:
    try:
        import cupy

        return cupy.cuda.runtime.getDeviceProperties(0)["name"].decode()
    except Exception:  # noqa: BLE001 - no CuPy, driver or device
        return None


def rollout_bench(samples: int = 2600, horizon: int = 50, names: list[str] | None = None,
                  repeats: int = 20) -> list[dict[str, Any]]:
    """Rollout timings (list of {name, samples, horizon, median_ms, p99_ms, ...}), speed-ups vs c-float32."""
    from codegen.bench import ALL, bench_rollout

    if names is None:
        names = [n for n in ALL if not n.startswith("cuda-") or gpu_name()]
    return _relative_to_c(bench_rollout(samples=samples, names=names, repeats=repeats,
                                        **_rollout_inputs(horizon)))


def _relative_to_c(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rollout rows, each timed row with its ratio to the c-float32 row's median (where there is one)."""
    base = next((r["median_ms"] for r in results if r["name"] == "c-float32" and "median_ms" in r), None)
    for r in results:
        if base and "median_ms" in r and r["name"] != "c-float32":
            r["slower_than_c_float32"] = r["median_ms"] / base
    return results


def controller_bench(kind: str, backend: str = "c", samples: int = 2600, horizon: int = 50,
                     repeats: int = 30, warmup: int = 5, fast_math: bool = False,
                     graph: bool = False, split: bool = False) -> dict[str, Any]:
    """Median / p99 wall time of one full `step()` of `kind` ('mmppi' or 'mppi'), and of its parts.
    cuda only: `graph`, the captured-graph step (`MPPISettings.cuda_graph`); `split`, the split rollout."""
    from mmppi.controller import MPPI, MultiModalMPPI
    from mmppi.settings import MPPISettings
    from model.vehicle import NX, State

    cls = {"mmppi": MultiModalMPPI, "mppi": MPPI}[kind]
    settings = MPPISettings(samples=samples, horizon=horizon, backend=backend,
                            cuda_fast_math=fast_math and backend == "cuda",
                            cuda_graph=graph and backend == "cuda",
                            cuda_rollout="split" if split and backend == "cuda" else "fused")
    ctl = cls(settings, v_ref_mps=BENCH_SPEED_MPS)
    x = np.zeros(NX)
    x[State.VX] = BENCH_SPEED_MPS
    obstacles = np.array(BENCH_OBSTACLES)
    parts: dict[str, list[float]] = {}
    times, fallbacks = [], 0
    with warnings.catch_warnings(record=True) as caught:  # a failing step falls back, with a warning
        warnings.simplefilter("always")
        for i in range(warmup + repeats):
            t0 = time.perf_counter()
            plan = ctl.step(x, obstacles)
            dt = time.perf_counter() - t0
            fallbacks += plan.fallback
            if i >= warmup:
                times.append(dt * 1e3)
                for key, value in plan.timings_ms.items():
                    parts.setdefault(key, []).append(value)
    active = sum(m.active for m in plan.modes)
    suffix = (("-fastmath" if settings.cuda_fast_math else "") + ("-graph" if settings.cuda_graph else "")
              + ("-split" if settings.cuda_rollout == "split" else ""))
    name = f"{kind}-{backend}-{ctl.settings.dtype}{suffix}-step"
    row = {"name": name, "samples": samples, "horizon": horizon,
           "median_ms": float(np.median(times)), "p99_ms": float(np.percentile(times, 99)),
           "repeats": repeats, "active_modes": active, "fallback_steps": fallbacks,
           "parts_median_ms": {k: float(np.median(v)) for k, v in parts.items()}}
    if fallbacks:  # the times are those of the braking fallback, not of the step: no valid row
        row["error"] = (f"{fallbacks} of {warmup + repeats} steps fell back: "
                        + "; ".join(sorted({str(w.message) for w in caught})))
    else:
        for w in caught:  # the warnings of steps that did not fall back, passed on
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        if kind == "mmppi" and active < len(plan.modes):  # the bench state has every mode active
            row["error"] = f"{active} of {len(plan.modes)} modes active: not the step this row times"
    return row


#: the NLP solver variants `nlp_bench` times: (name, NLPSettings fields)
NLP_VARIANTS = (("nlp-ipopt-generated", {"solver": "ipopt", "derivatives": "generated"}),
                ("nlp-ipopt-casadi", {"solver": "ipopt", "derivatives": "casadi"}),
                ("nlp-sqp-rti", {"solver": "sqp-rti"}))


#: (speed [m/s], obstacles) of the NLP bench: one obstacle 2 s ahead, 0.2 m right of the lane centre (the
#: BENCH_OBSTACLES situation, an obstacle exactly on the centre line, is symmetric: a local solver there
#: has no lateral gradient and IPOPT does not converge in 1000 iterations, docs/nlp.md)
NLP_BENCH_PROBLEM = (20.0, ((40.0, -0.2, 0.0, 0.0, 0.7),))


def nlp_bench(horizon: int = 50, repeats: int = 10) -> list[dict[str, Any]]:
    """One NLP solve of each `NLP_VARIANTS` on `NLP_BENCH_PROBLEM`, cold (no previous solution) and warm
    (the previous solution shifted, from the next state of its own plan):
    medians of `repeats`, iterations, time per iteration; IPOPT's split of a cold solve into function
    evaluations and the rest (linear algebra and its own work)."""
    from mmppi.nlp import NLPController, NLPSettings
    from model.vehicle import NX, State

    speed, obstacles = NLP_BENCH_PROBLEM
    x0 = np.zeros(NX)
    x0[State.VX] = speed
    obstacles = np.array(obstacles)
    rows = []
    for name, fields in NLP_VARIANTS:
        ctl = NLPController(NLPSettings(horizon=horizon, max_wall_time_s=float("inf"), **fields),
                            v_ref_mps=speed)
        for phase in ("cold", "warm"):
            times, iters, evals, phases = [], [], [], []
            for _ in range(repeats):
                ctl.reset()
                plan = ctl.step(x0, obstacles)
                if phase == "warm":
                    plan = ctl.step(plan.x_plan[1].copy(), obstacles)
                times.append(plan.timings_ms["solve"])
                st = ctl.solver.stats()
                iters.append(float(st.get("iter_count", float("nan"))))
                phases.append([plan.timings_ms.get(k, float("nan")) for k in ("preparation", "feedback")])
                evals.append(1e3 * sum(v for k, v in st.items() if k.startswith("t_wall_nlp_")))
            it = float(np.median(iters))
            row = {"name": f"{name}-{phase}", "samples": 1, "horizon": horizon,
                   "median_ms": float(np.median(times)), "p99_ms": float(np.percentile(times, 99)),
                   "repeats": repeats, "iterations": it, "ms_per_iteration": float(np.median(times)) / it,
                   "status": plan.status}
            if fields["solver"] == "ipopt":
                row["function_evaluations_ms"] = float(np.median(evals))
            else:
                row["preparation_ms"], row["feedback_ms"] = (float(v) for v in np.median(phases, axis=0))
            rows.append(row)
    return rows


#: what `run_bench` can time: everything, the sampling side (rollout + both sampling controllers), one part
BENCH_KINDS = ("all", "sampling", "rollout", "mmppi", "mppi", "nlp")


def _guarded(name: str, fn: Any, on_row: Any) -> list[dict[str, Any]]:
    """`fn()`'s rows, or one row {"name", "error"} if it raised (the other rows still run); each row is
    passed to `on_row` as it is done."""
    try:
        rows = fn()
    except Exception as err:  # noqa: BLE001 - one failing row must not lose the others
        log.warning(f"bench {name}: {type(err).__name__}: {err}")
        rows = [{"name": name, "error": f"{type(err).__name__}: {err}"}]
    for row in rows:
        if on_row is not None:
            on_row(row)
    return rows


def run_bench(kind: str = "all", backends: list[str] | None = None, samples: int = 2600, horizon: int = 50,
              repeats: int = 30, verbose: bool = True, fast_math: bool = False,
              on_row: Any = None) -> dict[str, Any]:
    """Everything `mmppi bench` measures, as one JSON-serialisable object {"machine", "results"}. A row
    that raises, or a control step that fell back, is a row with an "error" (the others still run);
    `on_row(row)` is called as each row is done."""
    backends = backends or (["c", "cuda"] if gpu_name() else ["c"])
    if "cuda" in backends:
        from codegen.backend_cuda import require_cupy

        require_cupy()  # CudaUnavailableError naming what is missing, not rows silently left out
    results: list[dict[str, Any]] = []
    if kind not in BENCH_KINDS:
        raise ValueError(f"bench kind {kind!r}: must be one of {BENCH_KINDS}")
    if kind in ("all", "sampling", "rollout"):
        names = ["c-float32", "c-float64", "casadi-map-serial", "casadi-map-thread", "casadi-codegen-c"]
        if "cuda" in backends:
            names += ["cuda-float32", "cuda-float32-split"]
        # the CasADi rows are the CPU reference of the c rows: with them only
        names = [n for n in names
                 if n.split("-")[0] in backends or n.startswith("casadi") and "c" in backends]
        if verbose:
            log.info(f"rollout, K = {samples}, T = {horizon}: {', '.join(names)} ...")
        for name in names:  # c-float32 first: each later row is streamed with its ratio to it
            rows = _guarded(name, lambda name=name: rollout_bench(samples, horizon, [name], max(repeats, 20)),
                            None)
            results += rows
            _relative_to_c(results)
            for row in rows if on_row is not None else ():
                on_row(row)
    for ctl in ("mmppi", "mppi"):
        if kind in ("all", "sampling", ctl):
            for backend in backends:
                if backend == "casadi":
                    continue
                if verbose:
                    log.info(f"{ctl} control step on {backend} ...")
                # cuda: the eager launches, the captured graph, and the graph over the split rollout
                for graph, split in ((False, False), (True, False), (True, True)) if backend == "cuda" \
                        else ((False, False),):
                    name = f"{ctl}-{backend}" + ("-graph" if graph else "") + ("-split" if split else "")
                    results += _guarded(name, lambda ctl=ctl, backend=backend, graph=graph, split=split: [
                        controller_bench(ctl, backend, samples, horizon, repeats, fast_math=fast_math,
                                         graph=graph, split=split)], on_row)
    if kind in ("all", "nlp"):
        if verbose:
            log.info("NLP solves (ipopt with generated / CasADi derivatives, sqp-rti), cold and warm ...")
        results += _guarded("nlp", lambda: nlp_bench(horizon, max(3, repeats // 3)), on_row)
    report = {"machine": machine_info(), "results": results}
    if verbose:
        print(format_table(report))
    return report


def format_table(report: dict[str, Any]) -> str:
    m = report["machine"]
    gpu = f", GPU {m['gpu']}" if "gpu" in m else ""
    lines = [f"machine: {m.get('cpu')} ({m.get('cores')} cores){gpu}",
             f"{'name':28s} {'K':>6s} {'T':>4s} {'median ms':>10s} {'p99 ms':>9s}  notes"]
    for r in report["results"]:
        if "median_ms" not in r:
            lines.append(f"{r['name']:28s} error: {r['error']}")
            continue
        note = f"INVALID: {r['error']}; " if r.get("error") else ""
        if "slower_than_c_float32" in r:
            note += f"{r['slower_than_c_float32']:.1f}x c-float32"
        if "parts_median_ms" in r:
            note += ", ".join(f"{k} {v:.2f}" for k, v in r["parts_median_ms"].items() if k != "total")
        if "iterations" in r:
            note = f"{r['iterations']:.0f} iterations, {r['ms_per_iteration']:.2f} ms each"
            if "function_evaluations_ms" in r:
                note += f", function evaluations {r['function_evaluations_ms']:.1f} ms"
            if "preparation_ms" in r:
                note += f" (preparation {r['preparation_ms']:.2f}, feedback {r['feedback_ms']:.2f})"
            note += f"; {r['status']}"
        if r["name"].startswith("pytorch_mppi"):
            ratios = [f"; {r[f'ratio_to_{k}']:.0f}x our {k} step" for k in ("mmppi", "mppi")
                      if f"ratio_to_{k}" in r]
            note = f"torch {r['torch']}, {r['threads']} threads" + "".join(ratios)
        if "wall_median_ms" in r:
            note += f" host wall {r['wall_median_ms']:.3f} ms"
        lines.append(f"{r['name']:28s} {r['samples']:6d} {r['horizon']:4d} {r['median_ms']:10.3f} "
                     f"{r['p99_ms']:9.3f}  {note}")
    return "\n".join(lines)


def write_gpu_bundle(directory: str | os.PathLike[str], samples: int = 2600, horizon: int = 50) -> Path:
    """The vehicle step's kernels and a C float64 reference for `python -m codegen.gpu_check` (no CasADi
    needed on the GPU machine)."""
    from codegen.gpu_check import write_bundle

    return write_bundle(directory, samples=samples, seed=0, meta={"model": "build_step(n_obstacles=2)"},
                        **_rollout_inputs(horizon))


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(prog="python -m mmppi.bench")
    parser.add_argument("--gpu-bundle", required=True, help="write a codegen.gpu_check bundle here")
    opts = parser.parse_args()
    print(write_gpu_bundle(opts.gpu_bundle))
