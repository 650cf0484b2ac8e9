"""Check and time the CUDA rollout kernels on a GPU machine from a bundle written elsewhere — no CasADi there.

On a machine with CasADi (and gcc), ``write_bundle`` writes into a directory the rollout sources and spec
(``RolloutSources.write``) plus ``reference.npz``: inputs for K samples and the C float64 reference outputs
(cost for all samples; u_used and traj for the first ``KEEP`` samples). On the GPU machine::

    python -m codegen.gpu_check --spec DIR [--repeats 100] [--large 65536]

checks cuda float64 (cost within 1e-11 relative) and float32 (99% of costs within 1e-3 relative, u/traj
within 1e-3 of max(|ref|, 1)), fused and split (``CudaRollout(split=True)``), times cuda-float32 of both
with CUDA events for the bundle's K and for ``--large`` samples (perturbations drawn on the device), and
prints one JSON object; with ``--out FILE`` it also rewrites that file after every item, so a call cut short
keeps what it measured. An item that raises is recorded (``errors``) and the others still run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

#: Samples whose full u_used and traj are kept in the reference (the rest: cost only, to keep it small).
KEEP = 64
#: Issue 11's target on an H100 for the device time of one rollout call at K = 2600, ms.
TARGETS_MS = {2600: 0.1}


def write_bundle(
    directory: str | Path, step_fn: Any, horizon: int, x0: np.ndarray, u_mean: np.ndarray, p: np.ndarray,
    u_lo: np.ndarray, u_hi: np.ndarray, eps_sigma: np.ndarray, samples: int = 2600, seed: int = 0,
    meta: dict[str, Any] | None = None,
) -> Path:  # fmt: skip
    """Write sources, spec and ``reference.npz`` for ``gpu_check`` into ``directory``; return it.

    Args as ``codegen.bench.bench_rollout``: x0 (nx,), u_mean (M, T, nu), p (M, np), bounds (nu,),
    eps_sigma (nu,). Samples are split into contiguous groups (``k * M // K``).
    """
    import codegen

    root = Path(directory)
    codegen.generate_rollout_sources(step_fn, meta=meta).write(root)
    u_mean = np.asarray(u_mean, dtype=np.float64)
    m, nu = u_mean.shape[0], u_mean.shape[2]
    eps = np.random.default_rng(seed).standard_normal((horizon, nu, samples)) * np.asarray(eps_sigma)[:, None]
    group = (np.arange(samples) * m // samples).astype(np.int32)
    args = dict(x0=np.asarray(x0, float), u_mean=u_mean, eps=eps, group=group, p=np.asarray(p, float),
                u_lo=np.asarray(u_lo, float), u_hi=np.asarray(u_hi, float))  # fmt: skip
    ref = codegen.compile_rollout(step_fn, horizon, backend="c", dtype="float64")
    res = ref(*args.values(), want_u=True, want_traj=True)
    np.savez_compressed(root / "reference.npz", horizon=horizon, eps_sigma=np.asarray(eps_sigma, float),
                        ref_cost=res.cost, ref_u_used=res.u_used[:, :, :KEEP], ref_traj=res.traj[:, :, :KEEP],
                        **args)  # fmt: skip
    return root


def _rel(got: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.abs(np.asarray(got, np.float64) - ref) / np.maximum(np.abs(ref), 1.0)


def check(directory: str | Path, repeats: int = 100, large: int = 65536,
          on_update: Any = None) -> dict[str, Any]:
    """Correctness and timing of the bundle's CUDA kernels (see module docstring); returns the report.
    `on_update(report)` is called after every item; an item that raises is recorded under "errors"."""
    import codegen

    root = Path(directory)
    data = dict(np.load(root / "reference.npz"))
    horizon = int(data["horizon"])
    names = ("x0", "u_mean", "eps", "group", "p", "u_lo", "u_hi")
    args = [data[n] for n in names]
    k = args[2].shape[2]
    report: dict[str, Any] = {
        "bundle": str(root),
        "samples": k,
        "horizon": horizon,
        "checks": {},
        "timings": [],
        "errors": {},
    }

    def attempt(key: str, fn: Any) -> None:
        try:
            fn()
        except Exception as err:  # noqa: BLE001 - one failing kernel must not lose the other items
            report["errors"][key] = f"{type(err).__name__}: {err}"
        if on_update is not None:
            on_update(report)

    for dtype, split in (("float64", False), ("float32", False), ("float64", True), ("float32", True)):
        name = f"cuda-{dtype}" + ("-split" if split else "")
        attempt(name, lambda dtype=dtype, split=split, name=name: _check_one(
            codegen, root, data, args, horizon, k, dtype, split, name, report))
    for split in (False, True):
        attempt("timing" + ("-split" if split else ""), lambda split=split: _time_sizes(
            codegen.load_rollout(root, backend="cuda", dtype="float32", horizon=horizon, split=split),
            args, data, horizon, k, large, repeats, report))
    from codegen.backend_cuda import require_cupy

    attempt("device", lambda: report.update(
        device=require_cupy().cuda.runtime.getDeviceProperties(0)["name"].decode()))
    report["ok"] = (len(report["checks"]) == 4 and not report["errors"]
                    and all(c["ok"] for c in report["checks"].values()))
    if on_update is not None:
        on_update(report)  # the saved file says it is complete ("ok" is written last)
    return report


def _check_one(codegen: Any, root: Path, data: dict[str, Any], args: list[Any], horizon: int, k: int,
               dtype: str, split: bool, name: str, report: dict[str, Any]) -> None:
    """One kernel's outputs against the C float64 reference, into report["checks"][name]."""
    ev = codegen.load_rollout(root, backend="cuda", dtype=dtype, horizon=horizon, split=split)
    cp = ev.cupy
    out = ev.alloc(k, want_u=True, want_traj=True)
    for a in (out.cost, out.u_used, out.traj):
        a.fill(cp.nan)  # poisoned: every element must be written
    res = ev(*[cp.asarray(a) for a in args], want_u=True, want_traj=True, out=out)
    cost, used, traj = (cp.asnumpy(a) for a in (res.cost, res.u_used, res.traj))
    rel = np.abs(cost.astype(np.float64) - data["ref_cost"]) / np.abs(data["ref_cost"])
    u_err = _rel(used[:, :, :KEEP], data["ref_u_used"]).max()
    x_err = _rel(traj[:, :, :KEEP], data["ref_traj"]).max()
    entry = {"worst_cost_rel": float(rel.max()), "frac_cost_within_1e-3": float(np.mean(rel <= 1e-3)),
             "u_used_err": float(u_err), "traj_err": float(x_err),
             "all_written": bool(np.isfinite(used).all() and np.isfinite(traj).all() and
                                 np.isfinite(cost).all())}  # fmt: skip
    if dtype == "float64":
        entry["ok"] = bool(entry["all_written"] and rel.max() <= 1e-11 and max(u_err, x_err) <= 1e-11)
    else:
        entry["ok"] = bool(entry["all_written"] and entry["frac_cost_within_1e-3"] >= 0.99
                           and max(u_err, x_err) <= 1e-3)  # fmt: skip
    report["checks"][name] = entry


def _time_sizes(ev: Any, args: list[Any], data: dict[str, Any], horizon: int, k: int, large: int,
                repeats: int, report: dict[str, Any]) -> None:
    """cuda-float32 timings of `ev` at the bundle's K and at `large` samples, appended to the report."""
    from codegen.bench import cuda_timing

    cp = ev.cupy
    name = "cuda-float32" + ("-split" if ev.split else "")
    for n in sorted({k, large}):
        if n == k:
            a = args
        else:
            nu = args[1].shape[2]
            eps = cp.random.standard_normal((horizon, nu, n), dtype=cp.float32) * cp.asarray(
                data["eps_sigma"], cp.float32)[:, None]  # fmt: skip
            group = (np.arange(n) * args[1].shape[0] // n).astype(np.int32)
            a = [args[0], args[1], eps, group, *args[4:]]
        t = cuda_timing(ev, [x if isinstance(x, cp.ndarray) else np.asarray(x) for x in a], repeats, 5,
                        name)  # fmt: skip
        if n in TARGETS_MS:
            t["target_ms"] = TARGETS_MS[n]
            t["meets_target"] = t["median_ms"] <= TARGETS_MS[n]
        report["timings"].append(t)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m codegen.gpu_check", description=__doc__.split("\n")[0])
    parser.add_argument("--spec", required=True, help="bundle directory written by write_bundle")
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--large", type=int, default=65536, help="second sample count to time")
    parser.add_argument("--out", type=Path, help="also write the report here after every item")
    opts = parser.parse_args(argv)

    def save(report: dict[str, Any]) -> None:
        tmp = opts.out.with_suffix(opts.out.suffix + ".tmp")
        tmp.write_text(json.dumps(report, indent=2))
        tmp.replace(opts.out)

    report = check(opts.spec, opts.repeats, opts.large, save if opts.out else None)
    print(json.dumps(report, indent=2))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
