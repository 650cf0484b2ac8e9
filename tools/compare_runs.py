"""Did a change alter any closed loop? Compare the runs of two campaigns or sweeps, run by run.

    .venv/bin/python tools/compare_runs.py results/campaign20_base results/after-my-change
    .venv/bin/python tools/compare_runs.py OLD_A OLD_B NEW          # the old runs from two folders

Each folder is a campaign's `--out` (its `sweep/runs.csv`) or a sweep's `--out` (its `runs.csv`). Runs are
matched on (scenario, controller, seed and the swept axes as they ran: ttc, mu, speed). For every matched
run it compares the outcome (success, how it ended, collision, off road, loss of control) and the metrics
(clearance, sideslip, speeds, time, the brake mode's largest share, the steps with the modes active),
exactly: the closed loop is deterministic for a given seed (without `--latency`), so the same code on the
same machine gives the same numbers to the last bit. Solve times are wall times and are not compared.

Prints how many runs are identical, each changed run (the first 30) with the fields that changed, marked
OUTCOME where its success changed, the largest difference of each metric and the successes per scenario
and controller on both sides. Exit status 0 when every matched run is identical, 1 when any differs, 2 for
bad input (a folder without a table, nothing to match).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

KEY = ["scenario", "controller", "seed", "ttc_used_s", "mu_used", "speed_used_mps"]
OUTCOME = ["success", "end", "collision", "off_road", "loss_of_control"]
#: changed runs listed one by one, at most
MAX_LISTED = 30
METRICS = ["min_clearance_m", "max_abs_sideslip_deg", "final_speed_mps", "speed_at_first_obstacle_mps",
           "sim_time_s", "mode_share_max_brake", "modes_active_steps"]


def load_runs(folder: Path) -> pd.DataFrame:
    """The tidy table of a campaign or sweep folder."""
    for table in (folder / "sweep" / "runs.csv", folder / "runs.csv"):
        if table.is_file():
            return pd.read_csv(table)
    raise ValueError(f"{folder}: no sweep/runs.csv or runs.csv (not a campaign or sweep folder)")


def _show(value) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def compare(old: pd.DataFrame, new: pd.DataFrame) -> tuple[pd.DataFrame, dict[str, float], list[str]]:
    """(the matched runs with a `changed` column, the largest |difference| per metric, report lines)."""
    for name, df in (("old", old), ("new", new)):
        if df.duplicated(KEY).any():
            raise ValueError(f"the {name} runs hold one run twice (same scenario, controller, seed and "
                             "axes): pass folders of different grids")
    m = new.merge(old, on=KEY, suffixes=("_new", "_old"))
    if m.empty:
        raise ValueError("no run of one side matches a run of the other (scenario, controller, seed, axes)")
    largest, differs = {}, {}
    for col in OUTCOME + METRICS:
        if f"{col}_new" not in m:
            continue
        a, b = m[f"{col}_new"], m[f"{col}_old"]
        if col in METRICS:
            a, b = a.astype(float), b.astype(float)
            diff = (a - b).abs()
            largest[col] = float(diff.max()) if diff.notna().any() else 0.0
        differs[col] = ~((a == b) | (a.isna() & b.isna()))
    changed = pd.concat(differs, axis=1).any(axis=1)
    m = m.assign(changed=changed)
    lines = [f"matched {len(m)} runs (new: {len(new)}, old: {len(old)}); identical: {int((~changed).sum())}, "
             f"changed: {int(changed.sum())}"]
    for i, r in m[changed].head(MAX_LISTED).iterrows():
        what = "OUTCOME " if r["success_new"] != r["success_old"] else ""
        fields = ", ".join(f"{c} {_show(r[f'{c}_old'])} -> {_show(r[f'{c}_new'])}"
                           for c, d in differs.items() if d[i])
        lines.append(f"  {what}changed: {r['scenario']} {r['controller']} seed {r['seed']}: "
                     f"{'success' if r['success_old'] else 'FAIL'} ({r['end_old']}) -> "
                     f"{'success' if r['success_new'] else 'FAIL'} ({r['end_new']}); {fields}")
    if changed.sum() > MAX_LISTED:
        lines.append(f"  ... and {int(changed.sum()) - MAX_LISTED} more")
    lines.append("largest |difference| per metric: " + ", ".join(f"{k} {v:.3g}" for k, v in largest.items()))
    counts = m.groupby(["scenario", "controller"]).agg(
        runs=("seed", "size"), success_old=("success_old", "sum"), success_new=("success_new", "sum"))
    lines.append(counts.to_string())
    commits = {side: sorted(map(str, df["commit"].dropna().unique()))
               for side, df in (("old", old), ("new", new)) if "commit" in df}
    if commits:
        lines.append("commits: " + "; ".join(f"{side} {', '.join(c)}" for side, c in commits.items()))
    return m, largest, lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="the folder(s) before the change, then the one after it")
    ap.add_argument("--against", help="the folder after the change (then every positional one is before)")
    args = ap.parse_args(argv)
    if args.against:
        old_dirs, new_dir = args.folders, args.against
    else:
        old_dirs, new_dir = args.folders[:-1], args.folders[-1]
    if not old_dirs:
        print("compare_runs: give a folder before the change and one after it", file=sys.stderr)
        return 2
    try:
        old = pd.concat([load_runs(Path(d)) for d in old_dirs], ignore_index=True)
        new = load_runs(Path(new_dir))
        m, _, lines = compare(old, new)
    except ValueError as err:
        print(f"compare_runs: {err}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 1 if m["changed"].any() else 0


if __name__ == "__main__":
    sys.exit(main())
