"""The sample-count study: MMPPI and the baseline at several K (RESULTS.md, "Fewer samples").

    .venv/bin/python tools/sample_study.py [--samples 32,128,512,2600] [--seeds 10] [--jobs 2]
        [--controllers mmppi,mppi,mppi-zero] [--variant 'LABEL=CONTROLLER:KEY=VALUE[;KEY=VALUE]']
        [--out results/sample-study] [--figure docs/figures/sample-study.png]

One campaign per K (`mmppi campaign --samples K`, the four reference scenarios, every other setting the
default) into OUT/K<K>/, and one per variant (a controller with `--setting` overrides, under its own label,
e.g. `mmppi-no-modes=mmppi:mode_split=[1,0,0,0]`) into OUT/K<K>/<label>/; a rerun at the same commit
resumes there. Then a Markdown table: per scenario,
controller and K the successes with a 95 % Wilson interval and how the other runs ended. It is printed and
written to OUT/sample_study.md with the commit and the machine. The figure shows the success rate against K
per scenario, one line per controller, with the intervals as error bars.
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scenarios.campaign import run_campaign, wilson_interval  # noqa: E402
from scenarios.runner import DEMO_SCENARIOS  # noqa: E402


def outcome(s: dict) -> str:
    """How one run ended, in the table's words."""
    if s["success"]:
        return "success"
    if s.get("collision"):
        return "collision"
    if s.get("loss_of_control"):
        return "loss of control"
    if s.get("off_road"):
        return "off road"
    if s.get("end") == "timeout" and s.get("stopped_clear_s") is not None:
        return "time-out after a stop, way clear"
    return str(s.get("end"))


def select(rows: dict[int, list[dict]], k: int, controller: str, scenario: str | None = None) -> list[dict]:
    """The runs at K = k of one controller, in one scenario (None: all four)."""
    return [s for s in rows[k] if s["controller"] == controller and scenario in (None, s["scenario"])]


def cell_text(runs: list[dict]) -> str:
    n, k = len(runs), sum(bool(s["success"]) for s in runs)
    lo, hi = wilson_interval(k, n)
    fails = Counter(outcome(s) for s in runs if not s["success"])
    tail = ", ".join(f"{c} {what}" for what, c in fails.most_common())
    return f"{k}/{n} [{lo:.2f}, {hi:.2f}]" + (f"; {tail}" if tail else "")


def table(rows: dict[int, list[dict]], controllers: tuple[str, ...]) -> str:
    ks = sorted(rows)
    head = "| scenario | controller | " + " | ".join(f"K = {k}" for k in ks) + " |"
    lines = [head, "|---|---|" + "---|" * len(ks)]
    for scen in DEMO_SCENARIOS:
        for ctl in controllers:
            cells = [cell_text(select(rows, k, ctl, scen)) for k in ks]
            lines.append(f"| {scen} | {ctl} | " + " | ".join(cells) + " |")
    for ctl in controllers:
        cells = [cell_text(select(rows, k, ctl)).split(";")[0] for k in ks]
        lines.append(f"| all four | {ctl} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_variant(text: str) -> tuple[str, str, dict]:
    """`LABEL=CONTROLLER:KEY=VALUE;KEY=VALUE` -> (label, controller, MPPISettings overrides)."""
    from scenarios.cli import _settings_overrides

    label, sep, rest = text.partition("=")
    controller, sep2, pairs = rest.partition(":")
    if not (sep and sep2 and label.strip() and controller.strip() and pairs.strip()):
        raise ValueError(f"--variant {text!r}: expected LABEL=CONTROLLER:KEY=VALUE[;KEY=VALUE]")
    return label.strip(), controller.strip(), _settings_overrides(pairs.split(";"))


def figure(rows: dict[int, list[dict]], controllers: tuple[str, ...], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenarios.figures import CONTROLLER_COLOURS

    ks = sorted(rows)
    fig, axes = plt.subplots(1, len(DEMO_SCENARIOS), figsize=(3.2 * len(DEMO_SCENARIOS), 3.6), sharey=True)
    for ax, scen in zip(axes, DEMO_SCENARIOS, strict=True):
        for j, ctl in enumerate(controllers):
            rate, lo, hi = [], [], []
            for k in ks:
                runs = select(rows, k, ctl, scen)
                n, ok = len(runs), sum(bool(s["success"]) for s in runs)
                a, b = wilson_interval(ok, n)
                rate.append(ok / max(n, 1))
                lo.append(rate[-1] - a)
                hi.append(b - rate[-1])
            # side by side, so that the bars do not hide each other
            x = [k * 1.07 ** (j - (len(controllers) - 1) / 2) for k in ks]
            ax.errorbar(x, rate, yerr=[lo, hi], marker="o", capsize=3, label=ctl,
                        color=CONTROLLER_COLOURS.get(ctl, "tab:gray"))
        ax.set_xscale("log", base=2)
        ax.set_xticks(ks, [str(k) for k in ks])
        ax.set_title(scen)
        ax.set_xlabel("samples K")
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("success rate (95 % Wilson interval)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(controllers), frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", default="32,128,512,2600", help="comma-separated K values")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--controllers", default="mmppi,mppi,mppi-zero")
    ap.add_argument("--variant", action="append", default=[],
                    help="LABEL=CONTROLLER:KEY=VALUE[;KEY=VALUE] (repeatable), e.g. "
                         "'mmppi-no-modes=mmppi:mode_split=[1,0,0,0]'")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "sample-study")
    ap.add_argument("--figure", type=Path, default=ROOT / "docs" / "figures" / "sample-study.png")
    args = ap.parse_args()
    try:
        ks = sorted({int(v) for v in args.samples.split(",")})
    except ValueError:
        ap.error(f"--samples {args.samples!r}: expected comma-separated integers")
    if not ks or ks[0] < 1:
        ap.error(f"--samples {args.samples!r}: every K must be >= 1")
    controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
    try:
        variants = [parse_variant(v) for v in args.variant]
    except ValueError as err:
        ap.error(str(err))
    labels = [label for label, _, _ in variants]
    clash = sorted({x for x in labels if labels.count(x) > 1 or x in controllers})
    if clash:  # the rows would be pooled with the controller's (or the other variant's) under one name
        ap.error(f"--variant label(s) {', '.join(clash)}: already a controller or another variant's label")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    t0 = time.perf_counter()
    rows = {}
    for k in ks:
        print(f"== K = {k}", flush=True)
        rows[k] = run_campaign(args.out / f"K{k}", controllers=controllers, seeds=args.seeds,
                               samples=k, jobs=args.jobs)
        for label, controller, overrides in variants:
            print(f"== K = {k}, {label}: {controller} with {overrides}", flush=True)
            runs = run_campaign(args.out / f"K{k}" / label, controllers=(controller,), seeds=args.seeds,
                                samples=k, jobs=args.jobs, overrides=overrides)
            rows[k] += [{**s, "controller": label} for s in runs]
    controllers += tuple(label for label, _, _ in variants)
    from mmppi.bench import machine_info

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=ROOT).stdout.strip()
    core_min = sum(s.get("wall_time_s", 0.0) for runs in rows.values() for s in runs) / 60
    described = "".join(f"; {label} = {ctl} with {over}" for label, ctl, over in variants)
    text = (f"Commit {commit}, {machine_info()['cpu']}, c backend, {args.seeds} seeds per cell, "
            f"{core_min:.0f} min of one core in all (this call: {(time.perf_counter() - t0) / 60:.0f} min of "
            f"wall time; runs done at the same commit are reused){described}.\n\n"
            + table(rows, controllers) + "\n")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "sample_study.md").write_text(text)
    print("\n" + text)
    print(f"wrote {args.out / 'sample_study.md'}, {figure(rows, controllers, args.figure)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
