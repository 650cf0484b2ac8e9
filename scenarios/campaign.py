"""Campaigns: several seeds per scenario and controller, aggregated into a markdown table (RESULTS.md).

`mmppi campaign --seeds 5` runs every (scenario, controller, seed) closed loop without figures, writes each
run's `summary.json` under `OUT/<scenario>/<controller>/seed<N>/`, and `OUT/results.md` with, per scenario
and controller: successes out of seeds, collisions, losses of control, off-road runs, minimum clearance
(min / median over seeds), peak sideslip (max / median), and solve time (mean of the runs' means, worst p99,
worst max).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from scenarios import catalog
from scenarios.closed_loop import run_closed_loop
from scenarios.runner import DEMO_SCENARIOS


def run_campaign(out_dir: Path, scenarios: tuple[str, ...] = DEMO_SCENARIOS,
                 controllers: tuple[str, ...] = ("mmppi", "mppi"), seeds: int = 5, backend: str = "c",
                 samples: int = 2600) -> list[dict[str, Any]]:
    rows = []
    for name in scenarios:
        scenario = catalog.load(name)
        for ctl in controllers:
            for seed in range(seeds):
                res = run_closed_loop(scenario, ctl, backend, seed, samples)
                s = res.summary
                run_dir = out_dir / name / ctl / f"seed{seed}"
                run_dir.mkdir(parents=True, exist_ok=True)
                (run_dir / "summary.json").write_text(json.dumps(s, indent=2) + "\n")
                print(f"{name:11s} {ctl:6s} seed {seed}: {'success' if s['success'] else 'FAIL':7s} "
                      f"({s['end']}), clearance {s['min_clearance_m']:.2f} m, "
                      f"beta {s['max_abs_sideslip_deg']:.1f} deg, solve {s['solve_ms']['mean']:.2f} ms",
                      flush=True)
                rows.append(s)
    table = aggregate_table(rows)
    (out_dir / "results.md").write_text(table)
    print("\n" + table)
    return rows


def aggregate_table(rows: list[dict[str, Any]]) -> str:
    head = ("| scenario | controller | success | collision | loss of control | off road | "
            "min clearance min / median [m] | peak sideslip max / median [deg] | "
            "solve mean / worst p99 / worst max [ms] |")
    lines = [head, "|" + "---|" * 9]
    keys = sorted({(r["scenario"], r["controller"]) for r in rows},
                  key=lambda k: (DEMO_SCENARIOS.index(k[0]) if k[0] in DEMO_SCENARIOS else 99, k[1]))
    for scen, ctl in keys:
        group = [r for r in rows if r["scenario"] == scen and r["controller"] == ctl]
        n = len(group)
        count = {k: sum(bool(r.get(k)) for r in group) for k in ("success", "collision", "loss_of_control",
                                                                  "off_road")}
        clear = np.array([np.nan if r["min_clearance_m"] is None else r["min_clearance_m"] for r in group])
        beta = np.array([r["max_abs_sideslip_deg"] for r in group])
        solve = [r["solve_ms"] for r in group]
        lines.append(
            f"| {scen} | {ctl} | {count['success']}/{n} | {count['collision']} | {count['loss_of_control']} "
            f"| {count['off_road']} | {np.nanmin(clear):.2f} / {np.nanmedian(clear):.2f} "
            f"| {beta.max():.1f} / {np.median(beta):.1f} "
            f"| {np.mean([s['mean'] for s in solve]):.2f} / {max(s['p99'] for s in solve):.2f} / "
            f"{max(s['max'] for s in solve):.2f} |")
    return "\n".join(lines) + "\n"
