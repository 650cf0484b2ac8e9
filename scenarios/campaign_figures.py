"""Figures of a campaign: every seed of every controller in one picture per scenario (`campaign.png`).

A campaign's cell files (`OUT/sweep/cells/*.json`) keep a compact 20 Hz track of each run
(`scenarios.sweep.compact_track`). Per scenario this draws, from all of them:

* the road, the obstacles (a moving one once a second, fading in, along its dotted track) and each run's
  path, one colour per controller; a failed run's path is dashed, with a cross where it first collided,
  left the road or lost control (at its end if none of these: a time-out);
* speed [km/h] over X [m], with the obstacles' initial X positions dotted;
* for each controller with extra modes: each mode's share of the weight over time, the median over the seeds
  and the band between the 10th and 90th percentile.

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
from scenarios.figures import CONTROLLER_COLOURS, MODE_COLOURS, _plt, _save, draw_road

log = logging.getLogger("mmppi")

#: the path panel shows the road and this much beside it [m]
ROAD_MARGIN_M = 4.0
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
    """`mmppi plot-campaign OUT`: the figures of every finished run in the campaign folder `OUT`."""
    from scenarios.sweep import done_cells

    if not (out_dir / "sweep" / "cells").is_dir():
        raise ValueError(f"{out_dir}: not a campaign folder (no sweep/cells; run `mmppi campaign --out "
                         f"{out_dir}` first)")
    return plot_campaign(list(done_cells(out_dir / "sweep").values()), out_dir)


def _controllers(runs: list[dict[str, Any]]) -> list[str]:
    order = list(CONTROLLER_COLOURS)
    names = {r["summary"]["controller"] for r in runs}
    return sorted(names, key=lambda n: (order.index(n) if n in order else len(order), n))


def _has_modes(runs: list[dict[str, Any]]) -> bool:
    """Whether any run's extra modes took weight (the baselines' tracks hold the prior alone)."""
    return any(max(r["track"].get(f"w_{m}", [0.0]) or [0.0]) > 0.0 for r in runs for m in MODES[1:])


def plot_scenario_runs(runs: list[dict[str, Any]], scenario: Any, path: Path) -> Path:
    """The scenario's figure (module docstring) from its tracked cells."""
    plt = _plt()
    controllers = _controllers(runs)
    by_ctl = {c: sorted((r for r in runs if r["summary"]["controller"] == c), key=lambda r: r["seed"])
              for c in controllers}
    moded = [c for c in controllers if _has_modes(by_ctl[c])]
    fig, axes = plt.subplots(2 + len(moded), 1, figsize=(12, 4.2 + 2.3 * (1 + len(moded))), squeeze=False,
                             gridspec_kw={"height_ratios": [1.5, 1.0] + [0.9] * len(moded)})
    ax_path, ax_speed = axes[0, 0], axes[1, 0]
    x_hi = max(max(r["track"]["x_m"]) for r in runs) + 10.0
    t_end = max(r["track"]["t_s"][-1] for r in runs)
    draw_road(ax_path, scenario, s_max=x_hi + 20.0)
    draw_obstacle_motion(ax_path, scenario, t_end)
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
    # the road and ROAD_MARGIN_M beside it: a run that slid far off (its cross marks where it left) or an
    # occluder tens of metres away would otherwise squash the road into a sliver
    edges_y = np.concatenate([scenario.path.edge_polyline(np.linspace(0.0, x_hi, 200), off)[1]
                              for off in (scenario.path.left_edge_m, scenario.path.right_edge_m)])
    lo, hi = ax_path.get_ylim()
    road_lo, road_hi = float(edges_y.min()) - ROAD_MARGIN_M, float(edges_y.max()) + ROAD_MARGIN_M
    ax_path.set_ylim(max(lo, road_lo), min(hi, road_hi))
    seeds = sorted({r["seed"] for r in runs})
    ax_path.set(xlabel="X [m]", ylabel="Y [m]",
                title=f"{scenario.name}: every run, seeds {seeds[0]}-{seeds[-1]} (dashed: failed, x: where)")
    ax_path.legend(fontsize=8, loc="upper left")
    for ob in scenario.obstacles:
        ax_speed.axvline(float(ob.centre(0.0)[0]), color="0.4", ls=":", lw=1.0)
    ax_speed.set(xlabel="X [m]  (dotted: the obstacles' initial X)", ylabel="speed [km/h]",
                 xlim=ax_path.get_xlim())
    ax_speed.legend(fontsize=8, loc="lower left")
    for ax, ctl in zip(axes[2:, 0], moded, strict=True):
        _plot_mode_shares(ax, by_ctl[ctl], ctl)
    fig.tight_layout()
    return _save(fig, path)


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


def draw_obstacle_motion(ax: Any, scenario: Any, t_end_s: float) -> None:
    """Each obstacle where it starts; one that moves also once a second until `t_end_s`, fading in, with
    its centre's track dotted (the runs pass it at different times, so no single instant fits them all)."""
    times = np.linspace(0.0, t_end_s, 200)
    for ob in scenario.obstacles:
        centres = np.array([ob.centre(float(t)) for t in times])
        moves = float(np.ptp(centres, axis=0).max()) > 0.1
        shown = np.arange(0.0, t_end_s + 1e-9, 1.0) if moves else np.array([0.0])
        for k, t in enumerate(shown):
            poly = ob.polygon(float(t))
            alpha = 0.9 if not moves else 0.15 + 0.6 * k / max(1, len(shown) - 1)
            ax.fill(poly[:, 0], poly[:, 1], color="tab:gray", alpha=alpha, zorder=3, lw=0)
        if moves:
            ax.plot(centres[:, 0], centres[:, 1], ":", color="0.3", lw=1.0, zorder=3)


def _plot_mode_shares(ax: Any, runs: list[dict[str, Any]], controller: str) -> None:
    """Median and percentile band over the seeds of each mode's share, on a common 20 Hz time grid (a
    run that ended earlier holds no value after its end)."""
    n = max(len(r["track"]["t_s"]) for r in runs)
    t = max((r["track"]["t_s"] for r in runs), key=len)
    for m in MODES:
        key = f"w_{m}"
        shares = np.full((len(runs), n), np.nan)
        for i, run in enumerate(runs):
            w = run["track"].get(key, [])
            shares[i, : len(w)] = w
        counted = np.sum(np.isfinite(shares), axis=0) > 0
        with np.errstate(all="ignore"):
            lo, hi = np.nanpercentile(shares[:, counted], BAND_PERCENTILES, axis=0)
            med = np.nanmedian(shares[:, counted], axis=0)
        tt = np.asarray(t)[counted]
        ax.fill_between(tt, lo, hi, color=MODE_COLOURS[m], alpha=0.2, lw=0)
        ax.plot(tt, med, color=MODE_COLOURS[m], lw=1.5, label=m)
    p_lo, p_hi = BAND_PERCENTILES
    ax.set(xlabel="t [s]", ylabel=f"{controller}\nmode share", ylim=(-0.05, 1.05),
           title=f"{controller}: each mode's share of the weight, median over {len(runs)} seeds "
                 f"(band: {p_lo:.0f}th-{p_hi:.0f}th percentile)")
    ax.title.set_fontsize(9)
    ax.legend(fontsize=8, ncol=len(MODES), loc="center right")
