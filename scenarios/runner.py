"""Runs that write files: one run (`mmppi run`), a side-by-side comparison (`mmppi compare`), the demo.

Each run directory holds `summary.json` (schema in docs/closed_loop.md), `trace.npz` (the 20 Hz time
series of `scenarios.closed_loop.TRACE_FIELDS`, plus the planned positions per step) and figures. The
summary is written last and atomically, so a run that crashed while writing its figures leaves no summary
that claims anything; it is strict JSON (a non-finite number becomes null, with the key listed under
`non_finite`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import secrets
from pathlib import Path
from typing import Any

import numpy as np

from scenarios import catalog
from scenarios.actuation import DEFAULT_ACTUATION
from scenarios.closed_loop import RunResult, run_closed_loop, run_settings
from scenarios.figures import plot_compare, plot_optimality, plot_snapshots, plot_timeseries
from scenarios.user_files import UserFiles

log = logging.getLogger("mmppi")  # progress and notes: stderr via the CLI (-v/-q); results: stdout

DEMO_SCENARIOS = ("dlc-ttc2.0", "dlc-ttc1.7", "occlusion", "dlc-low-mu")
#: A run of a scenario file keeps a copy of it as scenario.toml / scenario.xml (what `animate` redraws).
SCENARIO_COPY = "scenario"
SCENARIO_SUFFIXES = (".toml", ".xml")


def json_safe(obj: Any, where: str = "", bad: list[str] | None = None) -> Any:
    """`obj` with every non-finite float replaced by None (its key path appended to `bad`); numpy scalars
    become Python numbers."""
    bad = [] if bad is None else bad
    if isinstance(obj, dict):
        return {k: json_safe(v, f"{where}.{k}" if where else str(k), bad) for k, v in obj.items()}
    if isinstance(obj, set | frozenset):
        obj = sorted(obj)
    if isinstance(obj, list | tuple):
        return [json_safe(v, f"{where}[{i}]", bad) for i, v in enumerate(obj)]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        bad.append(where)
        return None
    return obj


def write_json_atomic(path: Path, data: dict[str, Any]) -> Path:
    """Write `data` as strict JSON (non-finite numbers as null, listed under `non_finite`) via a temporary
    file and an atomic rename: readers see the old file or the whole new one."""
    bad: list[str] = []
    safe = json_safe(data, bad=bad)
    if bad:
        safe["non_finite"] = bad
    return write_text_atomic(path, json.dumps(safe, indent=2, allow_nan=False) + "\n")


def write_text_atomic(path: Path, text: str) -> Path:
    """Write `text` via a temporary file in the same directory and an atomic rename, with the mode a plain
    `open` would give (the process's umask applied by the kernel; mkstemp's 0600 made summary.json
    unreadable to the others sharing a results folder)."""
    tmp = str(path.parent / f"{path.name}.{os.getpid()}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def padded_rollouts(result: RunResult) -> dict[str, np.ndarray]:
    """The sampled rollouts kept per step as fixed-size arrays for trace.npz: `rollouts_xy` (steps, n, T+1,
    2) NaN-padded and `rollout_modes` (steps, n) with -1 for padding (n the most kept in one step)."""
    steps = len(result.rollouts_xy)
    n = max((len(r) for r in result.rollouts_xy), default=0)
    points = result.plans_xy.shape[1] if result.plans_xy.ndim == 3 else 0
    xy = np.full((steps, n, points, 2), np.nan, np.float32)
    modes = np.full((steps, n), -1, np.int8)
    for k, (r, m) in enumerate(zip(result.rollouts_xy, result.rollout_modes, strict=True)):
        xy[k, : len(r)], modes[k, : len(m)] = r, m
    return {"rollouts_xy": xy, "rollout_modes": modes}


def write_run(result: RunResult, scenario: catalog.Scenario, out_dir: Path, figures: bool = True) -> Path:
    """The run's trace, figures and, last, its summary (see the module docstring)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    stale = out_dir / "summary.json"
    if stale.exists():
        stale.unlink()  # a crash below must not leave an older run's summary behind
    np.savez_compressed(out_dir / "trace.npz", plans_xy=result.plans_xy,
                        selected=np.array(result.selected), **padded_rollouts(result), **result.trace)
    if figures:
        plot_snapshots(result, scenario, out_dir / "snapshots.png")
        plot_timeseries([result], out_dir / "timeseries.png")
    write_json_atomic(out_dir / "summary.json", result.summary)
    return out_dir


def run_one(scenario_name: str, controller: str = "mmppi", backend: str | None = None,
            seed: int | None = None, samples: int | None = None, mu: float | None = None,
            ttc_s: float | None = None, speed_mps: float | None = None, plant: str = "double-track",
            latency: bool = False,
            out_dir: Path | None = None, verbose: bool = True, settings: Any = None,
            faults: Any = None, actuation: str = DEFAULT_ACTUATION, optimality: bool = False,
            user: Any = None, overrides: dict[str, Any] | None = None) -> RunResult:
    """One closed loop (`run_closed_loop`) with a progress line per simulated second; `user`: the
    `scenarios.user_files.UserFiles` of --vehicle / --settings (their task is used, the files are copied
    into `out_dir` and recorded in the summary); `overrides`: the MPPISettings fields that `settings` got
    from --settings / --setting, recorded as the summary's `settings_overrides` (sampling controllers).
    `backend`, `seed`, `samples`: as `scenarios.closed_loop.run_settings` resolves them with `settings`."""
    backend, seed, samples = run_settings(settings, backend, seed, samples)  # a contradiction: before output
    if out_dir is not None:
        # a run that fails below (or is interrupted) must not leave the folder's previous summary behind
        (out_dir / "summary.json").unlink(missing_ok=True)
    scenario = catalog.load(scenario_name).with_overrides(mu, ttc_s, speed_mps)
    # a scenario file's bytes as run (the copy in `out_dir` may be the file itself: `run DIR/scenario.toml`)
    scenario_file = None if scenario_name in catalog.available() else Path(scenario_name)
    scenario_bytes = scenario_file.read_bytes() if scenario_file is not None else b""
    say = log.info if verbose else None
    if verbose:
        if controller == "nlp":  # a CasADi NLP: no backend, no samples
            what = f"{getattr(settings, 'solver', 'ipopt')}, T = {getattr(settings, 'horizon', 50)}"
        else:  # resolved above with the settings (a --settings file or --setting may set them)
            what = f"{backend}, K = {samples}"
        log.info(f"{scenario.name}: {controller} ({what}, seed {seed}, plant {plant})")
    task = user.task if user is not None and user.vehicle_path else None
    result = run_closed_loop(scenario, controller, backend, seed, samples, plant, latency, progress=say,
                             settings=settings, faults=faults, actuation=actuation, optimality=optimality,
                             task=task)
    files = user.record() if user is not None else {}
    if files:
        result.summary["user_files"] = files
    if overrides and controller != "nlp":
        result.summary["settings_overrides"] = dict(overrides)
    if scenario_file is not None:
        result.summary["scenario_file"] = {"path": str(scenario_file.resolve()),
                                           "sha256": hashlib.sha256(scenario_bytes).hexdigest()}
    if verbose:
        print(_one_line(result.summary))
    if out_dir is not None:
        write_run(result, scenario, out_dir)
        for suffix in SCENARIO_SUFFIXES:  # an earlier run's copy would read as this run's scenario
            (out_dir / f"{SCENARIO_COPY}{suffix}").unlink(missing_ok=True)
        if scenario_file is not None:  # `mmppi animate RUN_DIR` finds it there
            (out_dir / f"{SCENARIO_COPY}{scenario_file.suffix.lower()}").write_bytes(scenario_bytes)
        (user if user is not None else UserFiles()).copy_into(out_dir)
        if verbose:
            log.info(f"  wrote {out_dir}/summary.json, trace.npz, snapshots.png, timeseries.png")
    return result


def compare(scenario_name: str, controllers: list[str], out_dir: Path, nlp_settings: Any = None,
            optimality: bool = False, mppi_settings: Any = None, **kwargs: Any) -> list[RunResult]:
    """Each controller on the scenario; `nlp_settings` (`NLPSettings`) for "nlp", `mppi_settings`
    (`MPPISettings`) for the sampling ones; `optimality`: the sampling controllers' plans scored against
    the NLP optimum at every step (`scenarios.optimality`)."""
    # the overrides as given, not the scenario's resolved values: a TTC passed on to a scenario that is not
    # revealed by TTC (occlusion) is refused (`Scenario.with_overrides`)
    overrides = {key: kwargs.pop(key, None) for key in ("mu", "ttc_s", "speed_mps")}
    scenario = catalog.load(scenario_name).with_overrides(**overrides)
    results = []
    for name in controllers:
        res = run_one(scenario_name, name, out_dir=out_dir / name, **overrides,
                      settings=nlp_settings if name == "nlp" else mppi_settings, optimality=optimality,
                      **kwargs)
        results.append(res)
    plot_compare(results, scenario, out_dir / "compare.png")
    plot_timeseries(results, out_dir / "timeseries.png")
    written = ["compare.png", "timeseries.png"]
    if plot_optimality(results, out_dir / "optimality.png"):
        written.append("optimality.png")
    log.info(f"  wrote {out_dir}/{', '.join(written)}")
    return results


def ending(s: dict[str, Any]) -> str:
    """How a run ended, with what made a run that reached its end fail: "goal; off road at 3.2 s",
    "timeout; stood still with the way clear at 5.5 s", "collision with A at 2.1 s"."""
    ev = s.get("events", {})

    def at(key: str) -> str:
        return f" at {ev[key]:.1f} s" if isinstance(ev.get(key), int | float) else ""

    hit = f"collision with {ev['collision_with']}" if ev.get("collision_with") else "collision"
    parts = [hit + at("collision_s") if s["end"] == "collision" else s["end"]]
    if s.get("collision") and s["end"] != "collision":
        parts.append(hit + at("collision_s"))
    if s.get("off_road"):
        parts.append("off road" + at("off_road_s"))
    if s.get("stopped_clear_s") is not None and s["end"] != "stopped":
        parts.append(f"stood still with the way clear at {s['stopped_clear_s']:.1f} s")
    return "; ".join(parts)


def _one_line(s: dict[str, Any]) -> str:
    clear = s["min_clearance_m"]
    verdict = "SUCCESS" if s["success"] else "FAIL" if s.get("valid", True) else "INVALID"
    shares = ", ".join(f"{m} {v:.2f}" for m, v in s.get("mode_share_max", {}).items() if v > 0)
    who = f"{s['controller']}: " if s.get("controller") else ""
    return (f"  -> {who}{verdict} ({ending(s)}), min clearance "
            f"{'n/a' if clear is None else f'{clear:.2f} m'}, "
            f"max |beta| {s['max_abs_sideslip_deg']:.1f} deg, "
            f"final speed {s['final_speed_mps'] * 3.6:.0f} km/h, solve mean {s['solve_ms']['mean']:.2f} ms "
            f"p99 {s['solve_ms']['p99']:.2f} ms max {s['solve_ms']['max']:.2f} ms, "
            f"wall {s['wall_time_s']:.1f} s"
            + (f"\n     fallback steps {s.get('fallback_steps', 0)}, "
               f"unconverged steps {s.get('unconverged_steps', 0)}"
               if s.get("fallback_steps") or s.get("unconverged_steps") else "")
            + (f"\n     largest mode shares after the reveal: {shares}" if shares else "")
            + (f"\n     invalid: {s['invalid_reason']}" if s.get("invalid_reason") else "")
            + (f"\n     no success of the controller: {s['controller_failure']}"
               if s.get("controller_failure") else "")
            + (f"\n     dropped plans (a solve of a period or more) {s['dropped_plans']}"
               if s.get("dropped_plans") else "")
            + (_optimality_line(s["optimality"]) if s.get("optimality") else ""))


def _optimality_line(o: dict[str, Any]) -> str:
    if o["gap_median"] is None:
        return f"\n     optimality: no step checked ({o['solved']} of {o['steps']} NLP solves converged)"
    return (f"\n     gap to the NLP optimum: median {100 * o['gap_median']:.1f} %, worst "
            f"{100 * o['gap_max']:.1f} % ({o['solved']} of {o['steps']} steps)")


def results_table(rows: list[dict[str, Any]]) -> str:
    head = ("| scenario | controller | success | end | min clearance [m] | max abs sideslip [deg] | "
            "final speed [km/h] | solve mean / p99 / max [ms] | modes selected |")
    lines = [head, "|" + "---|" * 9]
    for s in rows:
        clear = "n/a" if s["min_clearance_m"] is None else f"{s['min_clearance_m']:.2f}"
        ms = s["solve_ms"]
        modes = ", ".join(f"{k} {v}" for k, v in sorted(s["modes_selected"].items()))
        ok = "yes" if s["success"] else "no"
        lines.append(f"| {s['scenario']} | {s['controller']} | {ok} | {s['end']} "
                     f"| {clear} | {s['max_abs_sideslip_deg']:.1f} | {s['final_speed_mps'] * 3.6:.0f} | "
                     f"{ms['mean']:.2f} / {ms['p99']:.2f} / {ms['max']:.2f} | {modes} |")
    return "\n".join(lines) + "\n"


def demo(out_dir: Path, controllers: tuple[str, ...] = ("mmppi", "mppi"), backend: str = "c") -> Path:
    """MMPPI vs MPPI on the four reference scenarios; writes results/ with a markdown table and figures."""
    rows = []
    for name in DEMO_SCENARIOS:
        results = compare(name, list(controllers), out_dir / name, backend=backend)
        rows += [r.summary for r in results]
    table = results_table(rows)
    text = ("# mmppi demo: closed-loop results\n\n"
            f"Controllers {', '.join(controllers)} on the {len(DEMO_SCENARIOS)} reference scenarios "
            f"({backend} backend, K = 2600, T = 50, plant double-track at 1 kHz, controller at 20 Hz, "
            "lockstep).\n\n" + table + "\nFigures: `<scenario>/compare.png`, `<scenario>/timeseries.png`, "
            "`<scenario>/<controller>/snapshots.png`; an animation in "
            f"`{DEMO_SCENARIOS[0]}/{controllers[0]}/animation.gif`; all of it in `report.html`.\n")
    (out_dir / "README.md").write_text(text)
    print("\n" + table)
    log.info(f"wrote {out_dir}/README.md")
    from scenarios.animate import animate_run
    from scenarios.report import write_report

    first = out_dir / DEMO_SCENARIOS[0] / controllers[0]
    for path in animate_run(first):
        log.info(f"wrote {path}")
    log.info(f"wrote {write_report(out_dir, 'mmppi demo')}")
    return out_dir / "README.md"
