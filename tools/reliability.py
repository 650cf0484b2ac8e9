"""Regenerate RELIABILITY.md: the bad inputs (kept as tests) and their messages, the fault campaign, the soak.

    .venv/bin/python tools/reliability.py [--seeds 5] [--jobs 2] [--soak-s 2000] [--out results/reliability]

Each part prints its progress; the campaign's run summaries land under OUT/<fault>/. The page says which
commit and machine produced it.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import json
import platform
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ("dlc-ttc2.0", "dlc-ttc1.7", "occlusion", "dlc-low-mu")
CONTROLLERS = ("mmppi", "mppi")


def _load_test_module(name: str):
    """A test module by path (its tables of bad inputs are the source of the first section)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "tests" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _cli(argv: list[str]) -> tuple[int, str]:
    from scenarios.cli import main

    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue().strip().splitlines()[-1] if err.getvalue().strip() else ""


def bad_inputs(tmp: Path) -> list[tuple[str, str, str]]:
    """(what, exit code or exception, message) for the scenario-file cases of tests/test_scenario_files.py
    and the command-line, settings and fault cases of tests/test_reliability.py."""
    from mmppi.settings import MPPISettings
    from scenarios import catalog
    from scenarios.faults import Faults

    rows = []
    files = _load_test_module("test_scenario_files")
    for key, value, _ in files.BAD:
        path = tmp / "bad.toml"
        path.write_text(files.to_toml(files.with_change(key, value)))
        try:
            catalog.load(str(path))
            rows.append((f"scenario file `{key} = {value!r}`", "accepted", "-"))
        except ValueError as err:
            message = str(err).replace(str(path), "F")
            rows.append((f"scenario file `{key} = {value!r}`", "ValueError", message))
    checks = [
        ("`MPPISettings(samples=10_000_000)`", lambda: MPPISettings(samples=10_000_000)),
        ("`MPPISettings(mode_split=(0, 1, 1, 1))`", lambda: MPPISettings(mode_split=(0.0, 1, 1, 1))),
        ("`MPPISettings(temperature=nan)`", lambda: MPPISettings(temperature=float("nan"))),
        ("`Faults.parse(['dropout_s=-1'])`", lambda: Faults.parse(["dropout_s=-1"])),
    ]
    for what, fn in checks:
        try:
            fn()
            rows.append((what, "accepted", "-"))
        except ValueError as err:
            rows.append((what, "ValueError", str(err)))
    a_file = tmp / "a-file"
    a_file.write_text("")
    broken = tmp / "broken-run"  # {broken}: a run folder with a truncated summary.json (as CLI_BAD's test)
    broken.mkdir(exist_ok=True)
    (broken / "summary.json").write_text('{"scenario": ')
    (broken / "trace.npz").write_bytes(b"")
    cases = [["run", "no-such-scenario"], ["run", "curve", "--speed", "inf"],
             ["run", "curve", "--mu", "-1"], ["run", "curve", "--out", "{file}"],
             ["run", "curve", "--fault", "nope"],
             ["campaign", "--setting", "tempreature=3", "--out", "{dir}/c"],
             ["campaign", "--controllers", "mmppi,pid", "--out", "{dir}/c"],
             *(argv for argv, _ in _load_test_module("test_reliability").CLI_BAD)]
    for case in cases:
        argv = [a.format(file=a_file, dir=tmp, broken=broken) for a in case]
        code, message = _cli(argv)
        shown = " ".join(a.replace("{file}", "FILE").replace("{dir}", "DIR").replace("{broken}", "BROKEN_RUN")
                         for a in case)
        message = (message.replace(str(broken), "BROKEN_RUN").replace(str(a_file), "FILE")
                   .replace(str(tmp), "DIR"))
        rows.append((f"`mmppi {shown}`", f"exit {code}", message))
    return rows


def _stored(directory: Path, seeds: int) -> list[dict] | None:
    """A fault's run summaries from an earlier campaign in `directory`, if complete (all scenarios,
    controllers and seeds 0 .. seeds-1), else None."""
    rows = []
    for s in SCENARIOS:
        for c in CONTROLLERS:
            for k in range(seeds):
                path = directory / s / c / f"seed{k}" / "summary.json"
                if not path.is_file():
                    return None
                rows.append(json.loads(path.read_text()))
    return rows


def fault_campaign(out: Path, seeds: int, jobs: int, reuse: bool = False) -> dict[str, list[dict]]:
    from scenarios.campaign import run_campaign
    from scenarios.faults import PRESETS, Faults

    results = {}
    for name, faults in {"nominal": Faults(), **PRESETS}.items():
        stored = _stored(out / name, seeds) if reuse else None
        if stored is not None:
            print(f"== fault campaign: {name} (reusing {len(stored)} stored runs in {out / name})",
                  flush=True)
            results[name] = stored
            continue
        print(f"== fault campaign: {name}", flush=True)
        results[name] = run_campaign(out / name, SCENARIOS, CONTROLLERS, seeds, jobs=jobs, faults=faults)
    return results


def _soak(args: tuple[float, float]):
    from scenarios.soak import soak

    mu, duration = args
    return soak(mu, duration, progress=lambda text: print(text, flush=True))


def fault_table(results: dict[str, list[dict]]) -> str:
    from scenarios.campaign import wilson_interval

    cols = " | ".join(f"{s} {c}" for s in SCENARIOS for c in CONTROLLERS)
    head = f"| fault | {cols} | all, vs nominal |"
    lines = [head, "|" + "---|" * (2 + len(SCENARIOS) * len(CONTROLLERS))]
    nominal = {c: sum(r["success"] for r in results["nominal"] if r["controller"] == c) for c in CONTROLLERS}
    for name, rows in results.items():
        cells = []
        for s in SCENARIOS:
            for c in CONTROLLERS:
                g = [r for r in rows if r["scenario"] == s and r["controller"] == c]
                cells.append(f"{sum(r['success'] for r in g)}/{len(g)}")
        total = []
        for c in CONTROLLERS:
            ok = sum(r["success"] for r in rows if r["controller"] == c)
            n = sum(r["controller"] == c for r in rows)
            lo, hi = wilson_interval(ok, n)
            total.append(f"{c} {ok}/{n} [{lo:.2f}, {hi:.2f}] ({ok - nominal[c]:+d})")
        lines.append(f"| {name} | " + " | ".join(cells) + " | " + "; ".join(total) + " |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--soak-s", type=float, default=2000.0)
    ap.add_argument("--out", default="results/reliability")
    ap.add_argument("--reuse-campaign", action="store_true",
                    help="take each fault's runs from OUT/<fault>/ where an earlier run left them all")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    inputs = bad_inputs(out)
    print(f"{len(inputs)} bad inputs checked", flush=True)
    campaign = fault_campaign(out, args.seeds, args.jobs, args.reuse_campaign)
    print("== soak", flush=True)
    with ProcessPoolExecutor(max_workers=2) as pool:
        soaks = list(pool.map(_soak, [(1.0, args.soak_s), (0.3, args.soak_s)]))
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=ROOT).stdout.strip()
    from mmppi.bench import machine_info

    cpu = machine_info()["cpu"]
    text = [
        "# Reliability", "",
        f"Regenerated by `.venv/bin/python tools/reliability.py --seeds {args.seeds} "
        f"--soak-s {args.soak_s:g}` "
        f"at commit {commit} on {cpu} ({platform.platform()}), {time.strftime('%Y-%m-%d')}, in "
        f"{(time.perf_counter() - t0) / 60:.0f} min"
        + (" (with `--reuse-campaign`: the fault campaign's runs were taken from an earlier invocation, "
           "see each run's summary.json)" if args.reuse_campaign else "") + ".", "",
        "## Bad inputs (each kept as a test: tests/test_scenario_files.py, tests/test_reliability.py)", "",
        "| input | result | message (F = the file's path) |", "|---|---|---|",
        *[f"| {what} | {result} | {message.replace('|', '/')} |" for what, result, message in inputs], "",
        "## Fault campaign", "",
        f"Each fault (`scenarios/faults.py`, `--fault NAME`) x the four scenarios x {args.seeds} seeds x "
        "MMPPI "
        "and the baseline MPPI (c backend, K = 2600); successes per cell, and over all scenarios with a 95 % "
        "Wilson interval and the change against the nominal runs (the same seeds without a fault).", "",
        fault_table(campaign),
        "## Soak", "",
        "MMPPI driving the double-track plant on random situations (`scenarios/soak.py`: random reference "
        "speeds, random static and crossing obstacles, random disturbances on every command) at mu 1.0 and "
        "0.3:", "",
        "| mu | simulated [s] | control steps | non-finite values | fallbacks | steps near an obstacle | "
        "worst solve [ms] | wall [s] |", "|---|---|---|---|---|---|---|---|",
        *[f"| {r.mu} | {r.sim_time_s:.0f} | {r.control_steps} | {r.non_finite} | {r.fallbacks} "
          f"| {r.collisions} | {r.max_solve_ms:.1f} | {r.wall_s:.0f} |" for r in soaks], "",
    ]
    (ROOT / "RELIABILITY.md").write_text("\n".join(text))
    print("wrote RELIABILITY.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
