"""The BENCHMARKS.md section of one `tools/gpu_check.sh` run, from the files it wrote to $OUT.

    python tools/gpu_report.py OUT_DIR --commit SHA > section.md

Reads gpu.txt, gpu_check.json, gpu_variants.jsonl, bench.json (or the rows `mmppi bench --jsonl` streamed
to bench.jsonl) and bench_65536.json (each optional; from OUT_DIR, or from the *.tgz archives in it: the
device returns at most 8 files, so tools/gpu_check.sh's folder travels packed) and prints Markdown: the
kernel checks against the C float64 reference, the rollout timings, the NVRTC option sets, the control
steps, the peers, and the issue's GPU targets with met / not met. Rows with an error (a control step that
fell back to braking, an MMPPI step without its four modes) are listed, never timed against a target;
missing files are named.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tarfile
import tempfile
from pathlib import Path
from typing import Any

#: issue 11's GPU targets: (what, row name, field, limit in ms or as a ratio)
TARGETS = (
    ("full MMPPI step, K = 2600, median", "mmppi-cuda-float32{v}-step", "median_ms", 0.25),
    ("full MMPPI step, K = 2600, p99", "mmppi-cuda-float32{v}-step", "p99_ms", 0.4),
    ("full MMPPI step, K = 65536, median", "mmppi-cuda-float32{v}-step@65536", "median_ms", 1.5),
)
STEP_VARIANTS = ("", "-graph", "-graph-split")


def _valid(r: dict[str, Any]) -> bool:
    """A timed row without an error (`mmppi bench` marks a step that fell back, or an MMPPI step without
    its four modes, with one: such a step is fast and wrong)."""
    return not r.get("error") and "median_ms" in r


def _load(path: Path) -> Any:
    """A JSON file's content, or None if missing or unparsable; a .json bench report cut short (empty or
    unparsable) falls back to the rows `mmppi bench --jsonl` streamed beside it."""
    if path.suffix == ".jsonl":
        if not path.exists():
            return None
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip().startswith("{")]
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        rows = _load(path.with_suffix(".jsonl"))
        return {"results": rows} if rows else None


def _f(x: Any, digits: int = 3) -> str:
    return "" if x is None else f"{x:.{digits}f}" if isinstance(x, float) else str(x)


def report(out: Path, commit: str) -> str:
    gpu = (out / "gpu.txt").read_text().strip().splitlines()[-1] if (out / "gpu.txt").exists() else "?"
    check, variants = _load(out / "gpu_check.json"), _load(out / "gpu_variants.jsonl")
    bench, large = _load(out / "bench.json"), _load(out / "bench_65536.json")
    lines = [
        f"## {gpu.split(',')[0]} — commit {commit}",
        "",
        f"`tools/gpu_check.sh` (`nvidia-smi`: {gpu}); host wall times after device synchronisation, "
        "device times from CUDA events.",
        "",
    ]
    if check:
        lines += [
            "Kernel checks against the C float64 reference (`python -m codegen.gpu_check`):",
            "",
            "| kernel | worst cost error (rel.) | costs within 1e-3 | traj error | ok |",
            "|---|---|---|---|---|",
        ]
        for name, c in check["checks"].items():
            lines.append(
                f"| {name} | {c['worst_cost_rel']:.2e} | {c['frac_cost_within_1e-3']:.4f} | "
                f"{c['traj_err']:.2e} | {c['ok']} |"
            )
        lines += [
            "",
            "| rollout | K | device median [ms] | p99 [ms] | host wall [ms] | target [ms] |",
            "|---|---|---|---|---|---|",
        ]
        for t in check["timings"]:
            lines.append(
                f"| {t['name']} | {t['samples']} | {t['median_ms']:.4f} | {t['p99_ms']:.4f} | "
                f"{_f(t.get('wall_median_ms'))} | {_f(t.get('target_ms'))} |"
            )
        lines.append("")
    if variants:
        lines += [
            "NVRTC option sets on the current kernel, K = 2600 (`tools/gpu_variants.py`):",
            "",
            "| options | block | split | median [ms] | p99 [ms] | worst cost error | within 1e-3 |",
            "|---|---|---|---|---|---|---|",
        ]
        for v in variants:
            lines.append(
                f"| {v['options']} | {v['block']} | {v['split']} | {v['median_ms']:.4f} | "
                f"{v['p99_ms']:.4f} | {v['worst_cost_rel']:.2e} | {v['frac_within_1e-3']:.4f} |"
            )
        lines.append("")
    if check and check.get("errors"):
        lines += ["Kernel check items that raised:", ""]
        lines += [f"* {k}: {v}" for k, v in check["errors"].items()] + [""]
    rows, invalid = {}, []
    for rep, suffix in ((bench, ""), (large, "@65536")):
        for r in (rep or {}).get("results", []):
            if not _valid(r):
                invalid.append(r)
                continue
            rows[r["name"] + (suffix if r.get("samples") == 65536 else "")] = r
    if invalid:
        lines += ["Rows without a valid time (not used below):", ""]
        for r in invalid:
            why = r.get("error") or f"{r.get('active_modes')} of 4 modes active"
            lines.append(f"* {r['name']}: {why}")
        lines.append("")
    missing = [name for name, got in (("gpu_check.json", check), ("bench.json", bench),
                                      ("bench_65536.json", large)) if not got]
    if missing:
        lines += [f"Not measured (file missing or empty): {', '.join(missing)}.", ""]
    if rows:
        lines += [
            "`mmppi bench --backend cuda --backend c --controller sampling --peers` (and the MMPPI step at "
            "K = 65536):",
            "",
            "| name | K | median [ms] | p99 [ms] | notes |",
            "|---|---|---|---|---|",
        ]
        for name, r in rows.items():
            note = ", ".join(f"{k} {v:.3f}" for k, v in r.get("parts_median_ms", {}).items() if k != "total")
            if name.startswith("pytorch_mppi"):
                note = "; ".join(
                    f"{r[f'ratio_to_{k}']:.0f}x our {r.get(f'ours_{k}', k)}"
                    for k in ("mmppi", "mppi")
                    if f"ratio_to_{k}" in r
                )
            if "wall_median_ms" in r:
                note += ("; " if note else "") + f"host wall {r['wall_median_ms']:.3f}"
            lines.append(f"| {name} | {r['samples']} | {r['median_ms']:.4f} | {r['p99_ms']:.4f} | {note} |")
        lines += ["", "| target | best row | measured | limit | met? |", "|---|---|---|---|---|"]
        for what, pattern, field, limit in TARGETS:
            found = [rows[n] for v in STEP_VARIANTS if (n := pattern.format(v=v)) in rows]
            best = min(found, key=lambda r: r[field], default=None)
            if best is None:
                lines.append(f"| {what} | not measured | | {limit} ms | |")
            else:
                met = "yes" if best[field] <= limit else "**no**"
                lines.append(f"| {what} | {best['name']} | {best[field]:.3f} ms | {limit} ms | {met} |")
        # only kernels that passed their check against the float64 reference and raised nothing
        good = {n for n, c in (check or {}).get("checks", {}).items() if c.get("ok")}
        errors = (check or {}).get("errors", {})
        roll = [t for t in (check or {}).get("timings", []) if t["samples"] == 2600 and t["name"] in good
                and ("timing-split" if t["name"].endswith("-split") else "timing") not in errors]
        if roll:
            best = min(roll, key=lambda t: t["median_ms"])
            met = "yes" if best["median_ms"] <= 0.1 else "**no**"
            lines.append(
                f"| rollout, K = 2600, default precision | {best['name']} | {best['median_ms']:.3f} ms "
                f"| 0.1 ms | {met} |"
            )
        for name in ("pytorch_mppi-cpu", "pytorch_mppi-cuda"):
            r = rows.get(name)
            for k in ("mmppi", "mppi"):
                if r and f"ratio_to_{k}" in r:
                    met = "yes" if r[f"ratio_to_{k}"] >= 20 else "**no**"
                    lines.append(
                        f"| ratio to {name}, {k} | {r.get(f'ours_{k}', '')} | {r[f'ratio_to_{k}']:.0f}x "
                        f"| >= 20x | {met} |"
                    )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path, help="the $OUT directory of a tools/gpu_check.sh run")
    parser.add_argument("--commit", required=True, help="the commit the run used")
    opts = parser.parse_args()
    archives = sorted(opts.out.glob("*.tgz"), key=lambda a: a.stat().st_mtime)  # later ones win
    if not archives:
        print(report(opts.out, opts.commit))
        return
    with tempfile.TemporaryDirectory() as tmp:
        for archive in archives:
            with tarfile.open(archive) as tar:
                tar.extractall(tmp, filter="data")
        for f in opts.out.iterdir():  # loose files beside the archives win (the newest copies)
            if f.is_file() and f.suffix != ".tgz":
                shutil.copy(f, tmp)
        print(report(Path(tmp), opts.commit))


if __name__ == "__main__":
    main()
