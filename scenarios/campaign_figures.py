"""Figures of a campaign: every seed of every controller in one picture per scenario (`campaign.png`).

A campaign's cell files (`OUT/sweep/cells/*.json`) keep a compact 20 Hz track of each run
(`scenarios.sweep.compact_track`). Per scenario this draws, from all of them:

* the road to the goal, the obstacles (a moving one once a second, fading in, along its dotted track), the
  near edge of the occluders and each run's path, one colour per controller; a failed run's path is
  dashed, with a cross at the car's centre when it first collided, left the road or lost control (at its
  end if none of these: a time-out);
* speed [km/h] over X [m], with the obstacles' initial X positions dotted;
* for each controller whose extra modes took weight (MMPPI, mmppi-reroll): each mode's share of the weight
  over time, the median over the seeds and the band between the 10th and 90th percentile, while at least
  half of the runs go on.

All seeds rather than one: a single run can be picked to look good, the spread over 20 cannot. Written at
the end of `mmppi campaign` to `OUT/<scenario>/campaign.png`; `mmppi plot-campaign OUT` redraws them.
Cells written before the tracks existed have none and are left out (with a warning that counts them).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from mmppi.modes import MODES
from scenarios import catalog
from scenarios.figures import (
    CONTROLLER_COLOURS,
    MODE_COLOURS,
    draw_obstacle_motion,
    draw_road,
    pyplot,
    save_figure,
)

log = logging.getLogger("mmppi")

#: the path panel shows the road and this much beside it [m]
ROAD_MARGIN_M = 4.0
#: and this much of an occluder beyond the road [m]
OCCLUDER_SHOWN_M = 1.5
#: percentiles of the band around the median mode share
BAND_PERCENTILES = (10.0, 90.0)


def tracked_runs(cells: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """The cells with a track, grouped by their scenario as the campaign named it (a built-in name or a
    file's path); cells without a track are counted in a warning."""
    by_scenario: dict[str, list[dict[str, Any]]] = {}
    missing = 0
    for cell in cells:
        if not cell.get("track") or "summary" not in cell:
            missing += 1
            continue
        by_scenario.setdefault(cell["scenario"], []).append(cell)
    if missing:
        log.warning(f"campaign figures: {missing} of {len(cells)} runs have no track (written before tracks "
                    f"were kept) and are not drawn; rerun them in a fresh folder to draw them")
    return by_scenario


def plot_campaign(cells: list[dict[str, Any]], out_dir: Path) -> list[Path]:
    """`OUT/<scenario>/campaign.png` for each scenario with tracked runs; the paths written."""
    if not cells:
        raise ValueError(f"{out_dir}: no finished runs to draw (run `mmppi campaign --out {out_dir}` first)")
    written = []
    for ref, runs in tracked_runs(cells).items():
        try:
            scenario = catalog.load(ref)
        except ValueError as err:  # a scenario file given by a path relative to another folder, or moved
            log.warning(f"campaign figures: {err}; its {len(runs)} runs are not drawn")
            continue
        written.append(plot_scenario_runs(runs, scenario, out_dir / scenario.name / "campaign.png"))
    return written


def plot_campaign_dir(out_dir: Path) -> list[Path]:
    """`mmppi plot-campaign OUT`: the figures of the campaign folder `OUT`, from the runs of its table
    (`sweep/runs.csv`: the cells of its last campaign; cells of an earlier grid, commit or setting left in
    the folder are counted in a warning, never drawn, as the table never pools them)."""
    from scenarios.sweep import done_cells

    table = out_dir / "sweep" / "runs.csv"
    if not (out_dir / "sweep" / "cells").is_dir() or not table.is_file():
        raise ValueError(f"{out_dir}: not a campaign folder (no sweep/cells and sweep/runs.csv; run "
                         f"`mmppi campaign --out {out_dir}` first)")
    import pandas as pd

    ids = set(pd.read_csv(table, usecols=["cell_id"])["cell_id"].astype(str))
    done = done_cells(out_dir / "sweep")
    if foreign := len(set(done) - ids):
        log.warning(f"campaign figures: {foreign} cell files in {out_dir / 'sweep' / 'cells'} are not of the "
                    f"campaign in its table (another grid, commit or setting) and are not drawn")
    written = plot_campaign([row for key, row in done.items() if key in ids], out_dir)
    if not written:
        raise ValueError(f"{out_dir}: no figure written (no run of its table has a track)")
    return written


def _controllers(runs: list[dict[str, Any]]) -> list[str]:
    order = list(CONTROLLER_COLOURS)
    names = {r["summary"]["controller"] for r in runs}
    return sorted(names, key=lambda n: (order.index(n) if n in order else len(order), n))


def _has_modes(runs: list[dict[str, Any]]) -> bool:
    """Whether any run's extra modes took weight (the baselines' tracks hold the prior alone)."""
    return any(max(r["track"].get(f"w_{m}", [0.0]) or [0.0]) > 0.0 for r in runs for m in MODES[1:])


def plot_scenario_runs(runs: list[dict[str, Any]], scenario: Any, path: Path) -> Path:
    """The scenario's figure (module docstring) from its tracked cells."""
    plt = pyplot()
    controllers = _controllers(runs)
    by_ctl = {c: sorted((r for r in runs if r["summary"]["controller"] == c), key=lambda r: r["seed"])
              for c in controllers}
    moded = [c for c in controllers if _has_modes(by_ctl[c])]
    fig, axes = plt.subplots(2 + len(moded), 1, figsize=(12, 4.2 + 2.3 * (1 + len(moded))), squeeze=False,
                             gridspec_kw={"height_ratios": [1.5, 1.0] + [0.9] * len(moded)})
    ax_path, ax_speed = axes[0, 0], axes[1, 0]
    t_end_s = max(r["track"]["t_s"][-1] for r in runs)
    s_draw_m = _drawn_length_m(runs, scenario)
    draw_road(ax_path, scenario, s_max=s_draw_m)
    draw_obstacle_motion(ax_path, scenario, t_end_s)
    for ctl in controllers:
        colour = CONTROLLER_COLOURS.get(ctl)
        group = by_ctl[ctl]
        ok = sum(bool(r["summary"]["success"]) for r in group)
        for k, run in enumerate(group):
            tr, failed = run["track"], not run["summary"]["success"]
            style = {"color": colour, "lw": 0.9, "alpha": 0.55, "ls": "--" if failed else "-"}
            label = f"{ctl}: {ok}/{len(group)} succeed" if k == 0 else None
            ax_path.plot(tr["x_m"], tr["y_m"], label=label, **style)
            speed_kmh = 3.6 * np.hypot(tr["vx_mps"], tr["vy_mps"])
            ax_speed.plot(tr["x_m"], speed_kmh, label=label, **style)
            if failed:
                ax_path.plot(*failure_point(run), "x", color=colour, ms=7, mew=2)
    ax_path.set_ylim(*_path_panel_y_m(ax_path, scenario, s_draw_m))
    ax_path.set(xlabel="X [m]", ylabel="Y [m]",
                title=f"{scenario.name}: every run, {_seed_text(runs)} (dashed: failed; x: the car's centre "
                      f"when it first collided, left the road or lost control)")
    ax_path.title.set_fontsize(10)
    ax_path.legend(fontsize=8, loc="upper left")
    for ob in scenario.obstacles:
        ax_speed.axvline(float(ob.centre(ob.appears_s)[0]), color="0.4", ls=":", lw=1.0)
    ax_speed.set(xlabel="X [m]  (dotted: the obstacles' initial X)", ylabel="speed [km/h]",
                 xlim=ax_path.get_xlim())
    ax_speed.legend(fontsize=8, loc="lower left")
    for ax, ctl in zip(axes[2:, 0], moded, strict=True):
        _plot_mode_shares(ax, by_ctl[ctl], ctl)
    fig.tight_layout()
    return save_figure(fig, path)


def _seed_text(runs: list[dict[str, Any]]) -> str:
    seeds = sorted({int(r["seed"]) for r in runs})
    if len(seeds) == 1:
        return f"seed {seeds[0]}"
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"seeds {seeds[0]}-{seeds[-1]}"
    return "seeds " + ", ".join(map(str, seeds))


def _drawn_length_m(runs: list[dict[str, Any]], scenario: Any) -> float:
    """How much of the road to draw [m of arc length]: to the goal (or, without one, past the furthest
    run) and past every obstacle, whatever distance the runs covered."""
    path = scenario.path
    travelled = max(float(np.sum(np.hypot(np.diff(r["track"]["x_m"]), np.diff(r["track"]["y_m"]))))
                    for r in runs)
    s_m = scenario.goal_s_m if np.isfinite(scenario.goal_s_m) else travelled
    for ob in scenario.obstacles:
        x, y = ob.centre(ob.appears_s)
        s_m = max(s_m, path.nearest_s(float(x), float(y), 0.0, max(s_m, travelled) + 200.0))
    return float(s_m) + 20.0


def _path_panel_y_m(ax: Any, scenario: Any, s_draw_m: float) -> tuple[float, float]:
    """The path panel's Y range [m]: the road drawn (to the goal) and ROAD_MARGIN_M beside it, widened to
    the near edge of each occluder (the buildings that hide a crossing). Not to a run that slid far off
    the road (its cross marks where it left) nor to where a crossing obstacle starts, tens of metres to
    the side: either would squash the road and the paths into a sliver."""
    s = np.linspace(0.0, s_draw_m, 300)
    ys = [scenario.path.edge_polyline(s, off)[1] for off in (scenario.path.left_edge_m,
                                                             scenario.path.right_edge_m)]
    lo, hi = float(np.min(ys)) - ROAD_MARGIN_M, float(np.max(ys)) + ROAD_MARGIN_M
    for poly in scenario.occluders:
        y = np.asarray(poly)[:, 1]
        if y.min() > hi:
            hi = float(y.min()) + OCCLUDER_SHOWN_M
        elif y.max() < lo:
            lo = float(y.max()) - OCCLUDER_SHOWN_M
    auto_lo, auto_hi = ax.get_ylim()
    return max(auto_lo, lo), min(auto_hi, hi)


#: the events that mark where a failed run failed, the first of them in time
FAILURE_EVENTS = ("collision_s", "off_road_s", "loss_of_control_s")


def failure_point(run: dict[str, Any]) -> tuple[float, float]:
    """Where a failed run first collided, left the road or lost control (the track interpolated at that
    time); where it ended when none of these happened (a time-out, a stop that does not count)."""
    tr, events = run["track"], run["summary"].get("events") or {}
    times = [float(events[k]) for k in FAILURE_EVENTS if isinstance(events.get(k), int | float)]
    if not times:
        return tr["x_m"][-1], tr["y_m"][-1]
    t = min(times)
    return float(np.interp(t, tr["t_s"], tr["x_m"])), float(np.interp(t, tr["t_s"], tr["y_m"]))


def _plot_mode_shares(ax: Any, runs: list[dict[str, Any]], controller: str) -> None:
    """Median and percentile band over the seeds of each mode's share, on the common 20 Hz time grid,
    drawn while at least half of the runs are still going (after that a "median" would be one or two
    runs')."""
    n_steps = max(len(r["track"]["t_s"]) for r in runs)
    t_s = np.asarray(max((r["track"]["t_s"] for r in runs), key=len))
    running = np.sum([np.arange(n_steps) < len(r["track"]["t_s"]) for r in runs], axis=0)
    shown = running >= 0.5 * len(runs)
    for m in MODES:
        shares = np.full((len(runs), n_steps), np.nan)
        for i, run in enumerate(runs):
            w = run["track"].get(f"w_{m}", [])
            shares[i, : len(w)] = w
        with np.errstate(all="ignore"):
            lo, hi = np.nanpercentile(shares[:, shown], BAND_PERCENTILES, axis=0)
            med = np.nanmedian(shares[:, shown], axis=0)
        ax.fill_between(t_s[shown], lo, hi, color=MODE_COLOURS[m], alpha=0.2, lw=0)
        ax.plot(t_s[shown], med, color=MODE_COLOURS[m], lw=1.5, label=m)
    p_lo, p_hi = BAND_PERCENTILES
    ax.set(xlabel="t [s]", ylabel=f"{controller}\nmode share", ylim=(-0.05, 1.05),
           title=f"{controller}: each mode's share of the weight, median over {len(runs)} seeds (band: "
                 f"{p_lo:.0f}th-{p_hi:.0f}th percentile), while at least half of the runs go on")
    ax.title.set_fontsize(9)
    ax.legend(fontsize=8, ncol=len(MODES), loc="center right")
