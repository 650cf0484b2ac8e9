"""Did a change alter any closed loop? Compare the runs of two campaigns or sweeps, run by run.

    .venv/bin/python tools/compare_runs.py results/campaign20_base results/after-my-change
    .venv/bin/python tools/compare_runs.py OLD_A OLD_B NEW          # the old runs from two folders

Each folder is a campaign's `--out` (its `sweep/runs.csv`) or a sweep's `--out` (its `runs.csv`). Runs are
matched on (scenario, controller, seed and the swept axes as they ran: ttc, mu, speed). Every column both
tables have is compared exactly: the outcome (success, how it ended, collision, off road, loss of control,
stops), clearance, sideslip, yaw rate, lateral acceleration, speeds, duration, fallback steps, the steps
with the modes active or their variants, each mode's largest share. The closed loop is deterministic for a
given seed (without `--latency`), so the same code on the same machine gives the same numbers to the last
bit. Not compared: solve and wall times, where and when a run ran, the commit.

Prints how many new runs are identical, each changed run (the first 30) with the fields that changed, marked
OUTCOME where its success changed, each new run that has no old one, the largest difference of each
numeric column and the successes per scenario and controller on both sides. The old side may hold more runs
(several folders, other controllers). Exit status 0 when every new run has an identical old one, 1 when any
differs or has none, 2 for bad input (a folder without a table, nothing to match).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

KEY = ["scenario", "controller", "seed", "ttc_used_s", "mu_used", "speed_used_mps"]
#: columns that are not results of the closed loop: wall times, where and when it ran, the cell's name, the
#: axes as asked (the axes as they ran are in KEY)
NOT_COMPARED = {"solve_mean_ms", "solve_p99_ms", "solve_max_ms", "wall_s", "started_utc", "host", "cpu",
                "cores", "gpu", "python", "cc", "omp_threads", "commit", "cell_id", "version", "ttc_s", "mu",
                "speed_mps"}
#: changed runs listed one by one, at most
MAX_LISTED = 30


def load_runs(folder: Path) -> pd.DataFrame:
    """The tidy table of a campaign folder (its `sweep/`) or a sweep folder (`scenarios.sweep_figures`'s
    reader)."""
    from scenarios.sweep_figures import load_table

    try:
        return load_table(folder / "sweep" if (folder / "sweep").is_dir() else folder)
    except ValueError:
        raise ValueError(f"{folder}: no sweep/runs.csv or runs.csv (not a campaign or sweep "
                         "folder)") from None


def _show(old, new) -> str:
    """'old -> new', each to 4 digits, or exactly (repr) where 4 digits would print them alike."""
    if isinstance(old, float) and isinstance(new, float) and f"{old:.4g}" != f"{new:.4g}":
        return f"{old:.4g} -> {new:.4g}"
    return f"{old!r} -> {new!r}"


def _label(r: pd.Series, side: str) -> str:
    return f"{'success' if r[f'success_{side}'] else 'FAIL'} ({r[f'end_{side}']})"


def compare(old: pd.DataFrame, new: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame, dict[str, float],
                                                            list[str]]:
    """(the matched runs with a `changed` column, the new runs without an old one, the largest
    |difference| per numeric column, report lines). Every column both sides have is compared but
    NOT_COMPARED; a new run without an old one counts as changed (the old side may hold more runs:
    several campaigns, other controllers)."""
    for name, df in (("old", old), ("new", new)):
        if df.duplicated(KEY).any():
            raise ValueError(f"the {name} runs hold one run twice (same scenario, controller, seed and "
                             "axes): pass folders of different grids")
    m = new.merge(old, on=KEY, how="left", suffixes=("_new", "_old"), indicator=True)
    unmatched = m[m["_merge"] == "left_only"]
    m = m[m["_merge"] == "both"].drop(columns="_merge").reset_index(drop=True)
    if m.empty:
        raise ValueError("no run of one side matches a run of the other (scenario, controller, seed, axes)")
    columns = sorted((set(old.columns) & set(new.columns)) - NOT_COMPARED - set(KEY))
    one_side = sorted((set(old.columns) ^ set(new.columns)) - NOT_COMPARED)
    largest, differs = {}, {}
    for col in columns:
        a, b = m[f"{col}_new"], m[f"{col}_old"]
        if pd.api.types.is_numeric_dtype(a) and pd.api.types.is_numeric_dtype(b) and not (
                pd.api.types.is_bool_dtype(a) and pd.api.types.is_bool_dtype(b)):
            diff = (a.astype(float) - b.astype(float)).abs()
            largest[col] = float(diff.max()) if diff.notna().any() else 0.0
        differs[col] = ~((a == b) | (a.isna() & b.isna()))
    changed = pd.concat(differs, axis=1).any(axis=1)
    m = m.assign(changed=changed)
    lines = [f"matched {len(m)} of {len(new)} new runs (old: {len(old)}); identical: "
             f"{int((~changed).sum())}, changed: {int(changed.sum())}, without an old run: {len(unmatched)}"]
    for i, r in m[changed].head(MAX_LISTED).iterrows():
        what = "OUTCOME " if r["success_new"] != r["success_old"] else ""
        fields = ", ".join(f"{c} {_show(r[f'{c}_old'], r[f'{c}_new'])}" for c, d in differs.items() if d[i])
        lines.append(f"  {what}changed: {r['scenario']} {r['controller']} seed {r['seed']}: "
                     f"{_label(r, 'old')} -> {_label(r, 'new')}; {fields}")
    for _, r in unmatched.head(MAX_LISTED).iterrows():
        lines.append(f"  no old run: {r['scenario']} {r['controller']} seed {r['seed']} "
                     f"(ttc {r['ttc_used_s']}, mu {r['mu_used']}, speed {r['speed_used_mps']})")
    if int(changed.sum()) > MAX_LISTED or len(unmatched) > MAX_LISTED:
        lines.append(f"  ... (at most {MAX_LISTED} of each kind listed)")
    if one_side:
        lines.append(f"not compared, on one side only: {', '.join(one_side)}")
    lines.append("largest |difference|: " + ", ".join(f"{k} {v:.3g}" for k, v in largest.items()))
    counts = m.groupby(["scenario", "controller"]).agg(
        runs=("seed", "size"), success_old=("success_old", "sum"), success_new=("success_new", "sum"))
    lines.append(counts.to_string())
    commits = {side: sorted(map(str, df["commit"].dropna().unique()))
               for side, df in (("old", old), ("new", new)) if "commit" in df}
    if commits:
        lines.append("commits: " + "; ".join(f"{side} {', '.join(c)}" for side, c in commits.items()))
    return m, unmatched, largest, lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="the folder(s) before the change, then the one after it")
    args = ap.parse_args(argv)
    old_dirs, new_dir = args.folders[:-1], args.folders[-1]
    if not old_dirs:
        print("compare_runs: give a folder before the change and one after it", file=sys.stderr)
        return 2
    try:
        old = pd.concat([load_runs(Path(d)) for d in old_dirs], ignore_index=True)
        new = load_runs(Path(new_dir))
        m, unmatched, _, lines = compare(old, new)
    except ValueError as err:
        print(f"compare_runs: {err}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 1 if m["changed"].any() or len(unmatched) else 0


if __name__ == "__main__":
    sys.exit(main())
