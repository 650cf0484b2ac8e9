"""Success maps of a sweep (`mmppi plot-sweep DIR`), drawn from its tidy table `runs.parquet` / `runs.csv`.

* `success.png`: per controller, the success rate over two axes; each cell annotated with k/n and the 95 %
  Wilson interval (`scenarios.campaign.wilson_interval`, the campaign tables' own), the 50 % contour of the
  safe region drawn where the grid is at least 2 x 2.
* `difference.png`: the success rate of one controller minus another's (default: mmppi minus mppi).
* `clearance.png`: per controller, the median minimum clearance [m] over the same axes.

The axes are the swept values as they ran (`ttc_used_s`, `mu_used`, `speed_used_mps`); by default the two
with the most distinct values. Other axes are pooled (a cell holds every run with that pair of values).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger("mmppi")

#: the axes a map can use: table column -> label
MAP_AXES = {"ttc_used_s": "reveal TTC [s]", "mu_used": "friction mu [-]", "speed_used_mps": "speed [m/s]",
            "seed": "seed"}
#: command-line names of the axes
AXIS_NAMES = {"ttc": "ttc_used_s", "mu": "mu_used", "speed": "speed_used_mps", "seed": "seed"}


def load_table(directory: Path) -> Any:
    """The sweep's table (parquet where pyarrow is installed, else the csv)."""
    import pandas as pd

    parquet, csv = directory / "runs.parquet", directory / "runs.csv"
    try:
        return pd.read_parquet(parquet)
    except (ImportError, OSError, ValueError):
        if csv.is_file():
            return pd.read_csv(csv)
    raise ValueError(f"{directory}: no runs.parquet or runs.csv (run `mmppi sweep --out {directory}` first)")


def wilson(k: int, n: int) -> tuple[float, float]:
    """The 95 % Wilson interval of k successes in n runs (the same as the campaign tables')."""
    from scenarios.campaign import wilson_interval

    return wilson_interval(int(k), int(n))


def choose_axes(df: Any, x: str | None = None, y: str | None = None) -> tuple[str, str]:
    """Two map axes: the given ones (command-line names or columns), else the two with most values."""
    def column(name: str) -> str:
        col = AXIS_NAMES.get(name, name)
        if col not in MAP_AXES:
            raise ValueError(f"axis {name!r}: choose from {', '.join(AXIS_NAMES)}")
        return col

    if x and y:
        return column(x), column(y)
    ranked = sorted(MAP_AXES, key=lambda c: -df[c].nunique())
    picked = [column(v) for v in (x, y) if v]
    for c in ranked:
        if len(picked) == 2:
            break
        if c not in picked:
            picked.append(c)
    return picked[0], picked[1]


def grid(df: Any, x: str, y: str, value: str = "success", how: str = "mean") -> tuple[np.ndarray, ...]:
    """(x values, y values, the aggregate (ny, nx), successes k, runs n (ny, nx)); NaN where empty."""
    xs, ys = np.sort(df[x].dropna().unique()), np.sort(df[y].dropna().unique())
    agg = np.full((len(ys), len(xs)), np.nan)
    k = np.zeros((len(ys), len(xs)), int)
    n = np.zeros((len(ys), len(xs)), int)
    for (xv, yv), g in df.groupby([x, y]):
        i, j = int(np.searchsorted(ys, yv)), int(np.searchsorted(xs, xv))
        vals = g[value].astype(float).dropna()
        agg[i, j] = float(vals.median() if how == "median" else vals.mean()) if len(vals) else np.nan
        k[i, j], n[i, j] = int(g["success"].astype(bool).sum()), len(g)
    return xs, ys, agg, k, n


def _heat(ax: Any, xs: np.ndarray, ys: np.ndarray, values: np.ndarray, cmap: str, vmin: float, vmax: float):
    return ax.imshow(values, origin="lower", aspect="auto", cmap=cmap, vmin=vmin, vmax=vmax,
                     extent=(-0.5, len(xs) - 0.5, -0.5, len(ys) - 0.5))


def _ticks(ax: Any, xs: np.ndarray, ys: np.ndarray, x: str, y: str) -> None:
    ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
    ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
    ax.set(xlabel=MAP_AXES[x], ylabel=MAP_AXES[y])


def plot_sweep(directory: Path, x: str | None = None, y: str | None = None, a: str = "mmppi",
               b: str = "mppi") -> list[Path]:
    """The three figures (module docstring) into `directory`; the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = load_table(directory)
    if df.empty:
        raise ValueError(f"{directory}: the table has no runs")
    if "scenario" in df and df["scenario"].nunique() > 1:  # a map cell would pool the scenarios' runs
        raise ValueError(f"{directory}: the sweep holds {df['scenario'].nunique()} scenarios "
                         f"({', '.join(sorted(map(str, df['scenario'].unique())))}); a map cell would pool "
                         "their runs (and count one run twice where overrides make them equal): sweep one "
                         "scenario per folder")
    x, y = choose_axes(df, x, y)
    off_axis = int(df[[x, y]].isna().any(axis=1).sum())
    if off_axis:
        log.warning(f"plot-sweep: {off_axis} run(s) have no {x} or {y} value (e.g. a scenario not revealed "
                    "by TTC) and are not in the maps")
    controllers = sorted(dict.fromkeys(df["controller"]), key=lambda c: (c != a, c != b, c))
    written = []
    fig, axes = plt.subplots(1, len(controllers), figsize=(5.2 * len(controllers), 4.4), squeeze=False)
    for ax, ctl in zip(axes[0], controllers, strict=True):
        xs, ys, rate, k, n = grid(df[df["controller"] == ctl], x, y)
        im = _heat(ax, xs, ys, rate, "RdYlGn", 0.0, 1.0)
        for i in range(len(ys)):
            for j in range(len(xs)):
                if n[i, j]:
                    lo, hi = wilson(k[i, j], n[i, j])
                    ax.text(j, i, f"{k[i, j]}/{n[i, j]}\n[{lo:.2f}, {hi:.2f}]", ha="center", va="center",
                            fontsize=7)
        if len(xs) >= 2 and len(ys) >= 2 and np.isfinite(rate).all():
            ax.contour(np.arange(len(xs)), np.arange(len(ys)), rate, levels=[0.5], colors="k",
                       linewidths=1.5)
        _ticks(ax, xs, ys, x, y)
        ax.set_title(f"{ctl}: success rate (k/n, 95 % Wilson)")
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    written.append(_save(fig, directory / "success.png"))

    if a not in controllers or b not in controllers:
        log.warning(f"plot-sweep: no difference.png: the sweep has controllers {', '.join(controllers)}, not "
                    f"both --a {a} and --b {b}")
    else:
        xs, ys, ra, _, _ = grid(df[df["controller"] == a], x, y)
        xb, yb, rb, _, _ = grid(df[df["controller"] == b], x, y)
        same = xs.shape == xb.shape and ys.shape == yb.shape and np.allclose(xs, xb) and np.allclose(ys, yb)
        if not same:
            log.warning(f"plot-sweep: no difference.png: {a} and {b} ran on different grids")
        else:
            fig, ax = plt.subplots(figsize=(6, 4.6))
            diff = ra - rb
            im = _heat(ax, xs, ys, diff, "coolwarm_r", -1.0, 1.0)
            for i in range(len(ys)):
                for j in range(len(xs)):
                    if np.isfinite(diff[i, j]):
                        ax.text(j, i, f"{diff[i, j]:+.2f}", ha="center", va="center", fontsize=8)
            _ticks(ax, xs, ys, x, y)
            ax.set_title(f"success rate {a} minus {b}")
            fig.colorbar(im, ax=ax, fraction=0.046)
            fig.tight_layout()
            written.append(_save(fig, directory / "difference.png"))

    fig, axes = plt.subplots(1, len(controllers), figsize=(5.2 * len(controllers), 4.4), squeeze=False)
    finite = df["min_clearance_m"].astype(float)
    vmax = float(np.nanmax(finite)) if np.isfinite(finite).any() else 1.0
    for ax, ctl in zip(axes[0], controllers, strict=True):
        xs, ys, clear, _, n = grid(df[df["controller"] == ctl], x, y, "min_clearance_m", "median")
        im = _heat(ax, xs, ys, clear, "viridis", min(0.0, float(np.nanmin(finite))), vmax)
        for i in range(len(ys)):
            for j in range(len(xs)):
                if np.isfinite(clear[i, j]):
                    ax.text(j, i, f"{clear[i, j]:.2f}", ha="center", va="center", fontsize=7, color="w")
        _ticks(ax, xs, ys, x, y)
        ax.set_title(f"{ctl}: median minimum clearance [m]")
        fig.colorbar(im, ax=ax, fraction=0.046)
    fig.tight_layout()
    written.append(_save(fig, directory / "clearance.png"))
    return written


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["AXIS_NAMES", "MAP_AXES", "choose_axes", "grid", "load_table", "plot_sweep", "wilson"]
