"""Campaigns: several seeds per scenario and controller, aggregated into a markdown table (RESULTS.md).

`mmppi campaign --seeds 20 --jobs 2` is a preset of `mmppi sweep` (`scenarios.sweep`) over seeds only: every
(scenario, controller, seed) closed loop without figures, on `jobs` Dask workers (each with one OpenMP
thread, so the workers do not fight over the cores; `--jobs 1`: in this process), with a `[k/N]` line
and an ETA per finished run. The sweep's cell files and tidy table are in `OUT/sweep/`, so a rerun of an
interrupted campaign at the same commit resumes. Each run's `summary.json` lands in
`OUT/<scenario>/<controller>/seed<N>/` as it finishes; `OUT/results.md` (the aggregate table) is written
last, atomically, and an interrupted campaign removes the stale one first, so the folder never shows a table
that does not match its summaries. Then `OUT/<scenario>/campaign.png` draws every run of the scenario
(`scenarios.campaign_figures`: paths, speed over X, the mode shares over the seeds).

Per scenario and controller the table gives: successes with a 95 % Wilson interval, collisions, runs off
road, losses of control, the paper's behaviours (stops before the first obstacle; the brake mode's share
reaching 5 % after the reveal; the median speed at the first obstacle; passing it faster than the initial
speed), the minimum clearance (min / median), the peak sideslip (max / median), the median effective sample
size after the reveal, and solve times (mean of the runs' means, worst p99). A second table gives the
real-time view per scenario and controller: the steps that fell back, the NLP steps that applied an
unconverged iterate (`mmppi.nlp`), and the solve time [ms] (mean of the means, worst p99, worst max).
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from scenarios.actuation import ACTUATIONS, DEFAULT_ACTUATION
from scenarios.runner import DEMO_SCENARIOS, write_json_atomic, write_text_atomic

log = logging.getLogger("mmppi")  # progress and notes: stderr via the CLI (-v/-q); results: stdout

#: The brake mode counts as weighed when its share reaches this after the reveal (issue 9's criterion).
BRAKE_SHARE_WEIGHED = 0.05


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (0, 1 with n = 0)."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def campaign_spec(scenarios: tuple[str, ...] = DEMO_SCENARIOS,
                  controllers: tuple[str, ...] = ("mmppi", "mppi"), seeds: int = 5, backend: str = "c",
                  samples: int = 2600, first_seed: int = 0,
                  overrides: dict[str, Any] | None = None, faults: Any = None,
                  actuation: str = DEFAULT_ACTUATION, nlp_settings: Any = None, latency: bool = False,
                  task: Any = None) -> Any:
    """The campaign's `scenarios.sweep.SweepSpec` (a grid over seeds only), every value checked (ValueError
    naming the bad one): a caller checks with it before it creates anything."""
    from scenarios.sweep import SweepSpec

    if actuation not in ACTUATIONS:
        raise ValueError(f"actuation must be one of {', '.join(ACTUATIONS)}, got {actuation!r}")
    spec = SweepSpec(tuple(scenarios), seeds=seeds, first_seed=first_seed, controllers=tuple(controllers),
                     backend=backend, samples=samples, actuation=actuation,
                     overrides=tuple(sorted(dict(overrides or {}).items())), faults=faults,
                     nlp_settings=nlp_settings, latency=latency, task=task)
    spec.check()
    return spec


def run_campaign(out_dir: Path, scenarios: tuple[str, ...] = DEMO_SCENARIOS,
                 controllers: tuple[str, ...] = ("mmppi", "mppi"), seeds: int = 5, backend: str = "c",
                 samples: int = 2600, jobs: int = 1, first_seed: int = 0,
                 overrides: dict[str, Any] | None = None, faults: Any = None,
                 actuation: str = DEFAULT_ACTUATION, nlp_settings: Any = None,
                 latency: bool = False, task: Any = None) -> list[dict[str, Any]]:
    """Run the campaign (module docstring): a sweep over seeds only (`scenarios.sweep`), `jobs` Dask
    workers (1: in this process); `overrides` are `MPPISettings` fields for the sampling controllers."""
    from scenarios.sweep import folder_lock

    spec = campaign_spec(scenarios, controllers, seeds, backend, samples, first_seed, overrides, faults,
                         actuation, nlp_settings, latency, task)
    with folder_lock(out_dir):  # before anything in the folder changes
        return _run_campaign_locked(spec, out_dir, jobs)


def _run_campaign_locked(spec: Any, out_dir: Path, jobs: int) -> list[dict[str, Any]]:
    from scenarios.sweep import done_cells, run_sweep

    table_path = out_dir / "results.md"
    if table_path.exists():
        table_path.unlink()
    t0 = time.perf_counter()
    cells = spec.cells()
    cells_dir = out_dir / "sweep"
    done = done_cells(cells_dir)
    reused = [done[c["cell_id"]]["summary"] for c in cells if c["cell_id"] in done]
    # before any run the folder shows only this campaign's reused runs (a campaign cut short must not leave
    # another campaign's runs, or older runs in its own run folders, beside its own)
    _only_this_campaigns_summaries(out_dir, reused, set())
    count, n_runs = [0], len(cells) - len(reused)  # the counter and the ETA count the runs to run
    written: set[Path] = set()  # the summaries this campaign wrote as its runs finished

    def record(row: dict[str, Any]) -> None:
        count[0] += 1
        _record(row["summary"], out_dir, count[0], n_runs, t0)
        written.add(_run_dir(out_dir, row["summary"]))

    log.info(f"campaign: {len(cells)} runs, {len(reused)} already done in {cells_dir} (same code and "
             f"settings: reused), {n_runs} to run")
    run_sweep(spec, cells_dir, workers=jobs if jobs > 1 else 0, progress=False, on_result=record)
    done = done_cells(cells_dir)
    rows = [done[c["cell_id"]]["summary"] for c in cells]
    _only_this_campaigns_summaries(out_dir, rows, written)
    table = aggregate_table(rows) + "\n" + timing_table(rows) + failure_notes(rows) + provenance(spec, rows)
    write_text_atomic(table_path, table)
    print("\n" + table)
    log.info(f"wrote {table_path} (and a summary.json per run under {out_dir})")
    from scenarios.campaign_figures import plot_campaign

    figures = plot_campaign([done[c["cell_id"]] for c in cells], out_dir)
    if figures:
        log.info(f"figures: {', '.join(str(f) for f in figures)}")
    return rows


def _run_dir(out_dir: Path, s: dict[str, Any]) -> Path:
    return out_dir / s["scenario"] / s["controller"] / f"seed{s['seed']}"


def _only_this_campaigns_summaries(out_dir: Path, rows: list[dict[str, Any]], written: set[Path]) -> None:
    """Every run of this campaign has its `summary.json` (the reused ones written now; `written`: the run
    folders whose summary this campaign wrote already), and no other run has one: a folder reused with
    other seeds, settings or code shows only what its table counts."""
    ours = set()
    for s in rows:
        run_dir = _run_dir(out_dir, s)
        if run_dir not in written:
            run_dir.mkdir(parents=True, exist_ok=True)
            write_json_atomic(run_dir / "summary.json", s)
        ours.add(run_dir)
    scenarios = {s["scenario"] for s in rows}
    for path in out_dir.glob("*/*/seed*/summary.json"):
        if path.parent not in ours:
            path.unlink()
            with contextlib.suppress(OSError):  # the seed folder, if nothing else is in it
                path.parent.rmdir()
    for figure in out_dir.glob("*/campaign.png"):
        if figure.parent.name not in scenarios:
            figure.unlink()


def failure_notes(rows: list[dict[str, Any]]) -> str:
    """Lines naming the runs that the simulation, not the controller, ended (a plant failure), the invalid
    ones and those whose end was no success of the controller (`controller_failure`): all count as failures
    in the table above, which has no column for them."""
    lines = []
    for what, hit in (("ended in a plant failure", lambda r: r.get("end") == "plant_failure"),
                      ("are invalid", lambda r: r.get("valid") is False),
                      ("reached the goal or stopped, but not by their controller (a stop after braking "
                       "fallbacks, or no plan applied)", lambda r: bool(r.get("controller_failure")))):
        bad = [f"{r['scenario']} {controller_label(r)} seed {r['seed']}" for r in rows if hit(r)]
        if bad:
            lines.append(f"\n**{len(bad)} run(s) {what}** and count as failures above: {', '.join(bad)}.\n")
    return "".join(lines)


def provenance(spec: Any, rows: list[dict[str, Any]]) -> str:
    """The line that says what produced the tables: runs, code version, backend, K, plant, actuation,
    latency, settings, faults, vehicle."""
    from scenarios.sweep import _commit  # the version the cells were keyed by

    faults = spec.faults.changes if spec.faults is not None else {}
    parts = [f"{len(rows)} run(s)", f"code {_commit()}", f"backend {spec.backend}", f"K = {spec.samples}",
             f"plant {spec.plant}", f"actuation {spec.actuation}" + (", latency" if spec.latency else ""),
             f"settings {dict(spec.overrides) or 'defaults'}"]
    if faults:
        parts.append(f"faults {faults}")
    if spec.task is not None:
        parts.append("vehicle file")
    return "\nProduced by: " + "; ".join(parts) + ".\n"


def _record(s: dict[str, Any], out_dir: Path, k: int, n: int, t0: float) -> dict[str, Any]:
    run_dir = _run_dir(out_dir, s)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(run_dir / "summary.json", s)
    elapsed = time.perf_counter() - t0
    eta = elapsed / k * (n - k)
    clear = "n/a" if s["min_clearance_m"] is None else f"{s['min_clearance_m']:.2f} m"
    log.info(f"[{k}/{n}] {s['scenario']:11s} {s['controller']:12s} seed {s['seed']:2d}: "
          f"{'success' if s['success'] else 'FAIL':7s} ({s['end']}), clearance {clear}, "
          f"beta {s['max_abs_sideslip_deg']:.1f} deg, solve {s['solve_ms']['mean']:.2f} ms  "
          f"(elapsed {elapsed:.0f} s, ETA {eta:.0f} s)")
    return s


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else float("nan")


def _row(group: list[dict[str, Any]]) -> dict[str, Any]:
    """The aggregates of one (scenario, controller) group of runs."""
    n = len(group)
    count = {k: sum(bool(r.get(k)) for r in group) for k in ("success", "collision", "loss_of_control",
                                                              "off_road", "stopped_before_first_obstacle")}
    speeds = [r["speed_at_first_obstacle_mps"] for r in group
              if r.get("speed_at_first_obstacle_mps") is not None]
    ess = [r["ess_after_reveal"]["median"] for r in group if r.get("ess_after_reveal")]
    clear = [r["min_clearance_m"] for r in group if r["min_clearance_m"] is not None]
    return {
        "n": n, **count, "interval": wilson_interval(count["success"], n),
        "goal": sum(r.get("end") == "goal" for r in group),
        # stood still with the way ahead clear at some point (no success unless it drove on to the goal)
        "still_clear": sum(r.get("stopped_clear_s") is not None for r in group),
        "brake_weighed": sum(r.get("mode_share_max", {}).get("brake", 0.0) >= BRAKE_SHARE_WEIGHED
                             for r in group),
        "faster": sum(1 for r in group if r.get("speed_at_first_obstacle_mps") is not None
                      and r["speed_at_first_obstacle_mps"] > r.get("initial_speed_mps", math.inf)),
        "speed_kmh": 3.6 * _median(speeds), "ess": _median(ess),
        "clear_min": min(clear, default=float("nan")), "clear_median": _median(clear),
        "beta_max": max(r["max_abs_sideslip_deg"] for r in group),
        "beta_median": _median([r["max_abs_sideslip_deg"] for r in group]),
        "solve_mean": float(np.mean([r["solve_ms"]["mean"] for r in group])),
        "solve_p99": max(r["solve_ms"]["p99"] for r in group),
    }


def timing_table(rows: list[dict[str, Any]]) -> str:
    """Per (scenario, controller): runs, fallback steps, unconverged NLP steps, dropped plans (--latency),
    solve mean / p99 / max."""
    lines = ["| scenario | controller | runs | fallback steps | unconverged steps | dropped plans | "
             "solve mean / worst p99 / worst max [ms] |", "|" + "---|" * 7]
    for scen, ctl in _groups(rows):
        group = [r for r in rows if r["scenario"] == scen and controller_label(r) == ctl]
        mean = float(np.mean([r["solve_ms"]["mean"] for r in group]))
        p99, worst = max(r["solve_ms"]["p99"] for r in group), max(r["solve_ms"]["max"] for r in group)
        lines.append(f"| {scen} | {ctl} | {len(group)} | {sum(r.get('fallback_steps', 0) for r in group)} "
                     f"| {sum(r.get('unconverged_steps', 0) for r in group)} "
                     f"| {sum(r.get('dropped_plans', 0) for r in group)} "
                     f"| {mean:.1f} / {p99:.1f} / {worst:.1f} |")
    return "\n".join(lines) + "\n"


def _groups(rows: list[dict[str, Any]]) -> list[tuple[str, str]]:
    """The (scenario, controller label) pairs of the rows, in the demo's scenario order."""
    return sorted({(r["scenario"], controller_label(r)) for r in rows},
                  key=lambda k: (DEMO_SCENARIOS.index(k[0]) if k[0] in DEMO_SCENARIOS else 99, k[1]))


def controller_label(summary: dict[str, Any]) -> str:
    """The controller's name in tables: "nlp (sqp-rti)" for the NLP MPC with its solver, else the name."""
    solver = summary.get("nlp_solver")
    return f"{summary['controller']} ({solver})" if solver else summary["controller"]


def aggregate_table(rows: list[dict[str, Any]]) -> str:
    head = ("| scenario | controller | success [95 % CI] | reached goal | stood still, way clear | "
            "collision | off road | loss of control | "
            "stopped before 1st obstacle | brake share >= 5 % | median speed at 1st obstacle [km/h] | "
            "faster than initial at 1st obstacle | min clearance min / median [m] | "
            "peak sideslip max / median [deg] | median ESS after reveal | solve mean / worst p99 [ms] |")
    lines = [head, "|" + "---|" * 16]
    for scen, ctl in _groups(rows):
        a = _row([r for r in rows if r["scenario"] == scen and controller_label(r) == ctl])
        lo, hi = a["interval"]
        n = a["n"]
        lines.append(
            f"| {scen} | {ctl} | {a['success']}/{n} [{lo:.2f}, {hi:.2f}] | {a['goal']}/{n} "
            f"| {a['still_clear']}/{n} | {a['collision']} "
            f"| {a['off_road']} "
            f"| {a['loss_of_control']} | {a['stopped_before_first_obstacle']}/{n} | {a['brake_weighed']}/{n} "
            f"| {a['speed_kmh']:.0f} | {a['faster']}/{n} | {a['clear_min']:.2f} / {a['clear_median']:.2f} "
            f"| {a['beta_max']:.1f} / {a['beta_median']:.1f} | {a['ess']:.1f} "
            f"| {a['solve_mean']:.2f} / {a['solve_p99']:.2f} |")
    return "\n".join(lines) + "\n"
