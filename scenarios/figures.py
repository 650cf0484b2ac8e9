"""Figures of closed-loop runs (matplotlib, Agg): paper-style snapshots, time plots, comparisons."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mmppi.modes import MODES
from scenarios.catalog import Scenario
from scenarios.closed_loop import SIDESLIP_MIN_SPEED_MPS, RunResult

MODE_COLOURS = {"prior": "tab:blue", "brake": "tab:red", "accel": "tab:green", "evasive": "tab:orange",
                "fallback": "k"}
# controllers in colours no mode uses, so that a path and a mode share of one figure never look alike
CONTROLLER_COLOURS = {"mmppi": "tab:purple", "mppi": "tab:brown", "nlp": "tab:olive", "mppi-zero": "tab:pink",
                      "mmppi-reroll": "tab:cyan"}


def _metres(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.2f} m"


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def draw_road(ax, scenario: Scenario, s_max: float) -> None:
    path = scenario.path
    s = np.linspace(0.0, s_max, 400)
    for off, style in ((path.left_edge_m, "k-"), (path.right_edge_m, "k-")):
        ax.plot(*path.edge_polyline(s, off), style, lw=1.2)
    lane = 0.5 * (path.left_edge_m + path.right_edge_m)
    ax.plot(*path.edge_polyline(s, lane), "k--", lw=0.6, alpha=0.6)
    for poly in scenario.occluders:
        ax.fill(poly[:, 0], poly[:, 1], color="0.55", alpha=0.8, lw=0)


def drawn_road_m(trace: dict[str, np.ndarray], ahead_m: float = 120.0) -> float:
    """How much of the path to draw [m]: as far as the car came (its path position theta) plus the plans'
    reach (`ahead_m`: 2.5 s at 48 m/s); the driven distance where a trace has no theta."""
    if "theta_m" in trace:
        return float(np.nanmax(trace["theta_m"])) + ahead_m
    return float(np.sum(np.hypot(np.diff(trace["x_m"]), np.diff(trace["y_m"])))) + ahead_m


def road_centre_y(scenario: Scenario, x_m: float, y_m: float, s_max: float) -> float:
    """Y [m] of the road's centre line (midway between the edges) nearest the point (x, y): where a view of
    the car centres. A road anywhere in the world (a re-centred CommonRoad map starts hundreds of metres
    from y = 0), not only one along y = 0."""
    path = scenario.path
    cx, cy = path.edge_polyline(np.linspace(0.0, s_max, 1000), 0.5 * (path.left_edge_m + path.right_edge_m))
    return float(cy[int(np.argmin((cx - x_m) ** 2 + (cy - y_m) ** 2))])


def draw_obstacles(ax, scenario: Scenario, t_s: float, seen: bool = True) -> None:
    import matplotlib.patches as mp

    for ob in scenario.obstacles:
        if not ob.present(t_s):
            continue
        poly = ob.polygon(t_s)
        ax.fill(poly[:, 0], poly[:, 1], color="tab:gray" if seen else "0.85", alpha=0.9, zorder=3)
        for c in ob.circle_centres(t_s):
            ax.add_patch(mp.Circle(c, ob.circle_radius_m, fill=False, ls=":", color="k", lw=0.8, zorder=3))


def draw_obstacle_motion(ax, scenario: Scenario, t_end_s: float) -> None:
    """Each obstacle where it starts; one that moves also once a second until `t_end_s`, fading in, with
    its centre's track dotted (runs pass it at different times, so no single instant fits them all: a
    comparison's figure drew a crossing car only where it was at the end, off the picture);
    a recorded road user only while it is in the scene."""
    for ob in scenario.obstacles:
        times = [t for t in np.linspace(0.0, t_end_s, 200) if ob.present(float(t))]
        if not times:
            continue
        centres = np.array([ob.centre(float(t)) for t in times])
        moves = float(np.ptp(centres, axis=0).max()) > 0.1
        shown = ([t for t in np.arange(0.0, t_end_s + 1e-9, 1.0) if ob.present(float(t))] or [times[0]]) \
            if moves else [times[0]]
        for k, t in enumerate(shown):
            poly = ob.polygon(float(t))
            alpha = 0.9 if not moves else 0.15 + 0.6 * k / max(1, len(shown) - 1)
            ax.fill(poly[:, 0], poly[:, 1], color="tab:gray", alpha=alpha, zorder=3, lw=0)
        if moves:
            ax.plot(centres[:, 0], centres[:, 1], ":", color="0.3", lw=1.0, zorder=3)


def snapshot_steps(result: RunResult, scenario: Scenario | None = None) -> list[int]:
    """Just after the reveal (the modes have seen the obstacles), the closest approach to an obstacle after
    it (centre to centre; half-way to the end without obstacles or `scenario`), the end."""
    n = len(result.plans_xy)
    first = min(result.reveal_step + 1, n - 1) if result.reveal_step is not None else 0
    middle = (first + n - 1) // 2
    if scenario is not None and scenario.obstacles and first < n - 1:
        tr = result.trace
        t = [float(v) for v in tr["t_s"]]
        gap = [min((math.hypot(tr["x_m"][k] - c[0], tr["y_m"][k] - c[1])
                    for c in (ob.centre(t[k]) for ob in scenario.obstacles if ob.present(t[k]))),
                   default=math.inf)
               for k in range(first, n)]
        middle = first + int(np.argmin(gap))
    return sorted({first, middle, n - 1})


def plot_snapshots(result: RunResult, scenario: Scenario, path: Path) -> Path:
    """Reveal / closest approach / end: road, obstacles, executed path, plan and sampled rollouts by mode."""
    plt = pyplot()
    steps = snapshot_steps(result, scenario)
    tr = result.trace
    fig, axes = plt.subplots(len(steps), 1, figsize=(12, 2.6 * len(steps)), squeeze=False)
    x_all = np.concatenate([tr["x_m"], result.plans_xy[:, :, 0].ravel()])
    x_lo, x_hi = float(np.nanmin(x_all)) - 5, float(np.nanmax(x_all)) + 5
    # the whole of an obstacle that reaches into that range (a truck the car stopped short of)
    near = [ob.polygon(tr["t_s"][k])[:, 0] for k in steps for ob in scenario.obstacles
            if ob.present(tr["t_s"][k]) and x_lo - 20 < ob.centre(tr["t_s"][k])[0] < x_hi + 20]
    if near:
        x_lo, x_hi = min(x_lo, float(np.min(near)) - 2), max(x_hi, float(np.max(near)) + 2)
    s_road = drawn_road_m(tr)
    for ax, k in zip(axes[:, 0], steps, strict=True):
        t = tr["t_s"][k]
        draw_road(ax, scenario, s_max=s_road)
        draw_obstacles(ax, scenario, t)
        for xy, m in zip(result.rollouts_xy[k], result.rollout_modes[k], strict=True):
            ax.plot(xy[:, 0], xy[:, 1], color=MODE_COLOURS[MODES[int(m)]], lw=0.5, alpha=0.35)
        ax.plot(tr["x_m"][: k + 1], tr["y_m"][: k + 1], "k-", lw=1.8, label="executed")
        ax.plot(result.plans_xy[k][:, 0], result.plans_xy[k][:, 1], "m-", lw=2.0, label="plan")
        ax.plot(tr["x_m"][k], tr["y_m"][k], "ko", ms=4)
        ax.set_title(f"t = {t:.2f} s, v = {tr['vx_mps'][k] * 3.6:.0f} km/h, selected: {result.selected[k]}",
                     fontsize=9)
        ax.set_xlim(x_lo, x_hi)
        y_mid = road_centre_y(scenario, float(tr["x_m"][k]), float(tr["y_m"][k]), s_road)
        ax.set_ylim(y_mid - 9.0, y_mid + 9.0)
        ax.set_ylabel("Y [m]")
    # the rollouts' modes that occur in the drawn steps, then the executed path and the plan
    drawn = sorted({int(m) for k in steps for m in result.rollout_modes[k]})
    names = [MODES[m] for m in drawn]
    handles = [plt.Line2D([], [], color=MODE_COLOURS[n], lw=2) for n in names]
    handles += [plt.Line2D([], [], color="k", lw=1.8), plt.Line2D([], [], color="m", lw=2.0)]
    axes[0, 0].legend(handles, [f"rollouts: {n}" for n in names] + ["executed", "plan"], loc="upper left",
                      fontsize=7, ncol=len(handles))
    axes[-1, 0].set_xlabel("X [m]")
    s = result.summary
    fig.suptitle(f"{s['scenario']} - {s['controller']}: {'success' if s['success'] else 'FAIL'} "
                 f"({s['end']}), min clearance {_metres(s['min_clearance_m'])}", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_timeseries(results: list[RunResult], path: Path) -> Path:
    """Speed, steering, ax, sideslip, yaw rate, friction usage, the mode shares of the multi-modal runs and
    the effective sample size over time."""
    plt = pyplot()
    fig, axes = plt.subplots(4, 2, figsize=(12, 10.5), sharex=True)
    panels = [("vx_mps", 3.6, "speed [km/h]"), ("steer_rad", np.degrees(1.0), "road-wheel steer [deg]"),
              ("ax_mps2", 1.0, "a_x [m/s^2]"), ("sideslip_rad", np.degrees(1.0), "sideslip [deg]"),
              ("r_radps", 1.0, "yaw rate [rad/s]"),
              ("friction_use", 1.0, "max tyre friction use [-] (1 = mu F_z)")]
    ax_share, ax_ess = axes[3]
    styles = ("-", "--", ":", "-.")
    multimodal = [r for r in results if r.summary["controller"].startswith("mmppi")]
    for res in results:
        tr, name = res.trace, res.summary["controller"]
        colour = CONTROLLER_COLOURS.get(name)
        # sideslip atan2(vy, vx) is noise near standstill (+-180 deg at rest): drawn above the summary's
        # speed floor only, as the summary counts it
        moving = np.hypot(tr["vx_mps"], tr["vy_mps"]) > SIDESLIP_MIN_SPEED_MPS
        for ax, (key, scale, label) in zip(axes.ravel(), panels, strict=False):
            values = tr[key] * scale
            if key == "sideslip_rad":
                values = np.where(moving, values, np.nan)
                label = f"sideslip [deg] (above {SIDESLIP_MIN_SPEED_MPS:g} m/s)"
            ax.plot(tr["t_s"], values, color=colour, label=name)
            ax.set_ylabel(label)
        ax_ess.plot(tr["t_s"], tr["ess"], color=colour, label=name)
        if "reveal_s" in res.events:
            for ax in axes.ravel():
                ax.axvline(res.events["reveal_s"], color=colour, ls=":", lw=0.8)
    for res, style in zip(multimodal, styles, strict=False):
        tr = res.trace
        for m in MODES:
            ax_share.plot(tr["t_s"], tr[f"w_{m}"], color=MODE_COLOURS[m], ls=style,
                          label=f"{m} ({res.summary['controller']})")
    ax_share.set(ylabel="mode share of the weight", ylim=(-0.05, 1.05))
    if multimodal:
        ax_share.legend(fontsize=7, ncol=2)
    ess = np.concatenate([r.trace["ess"] for r in results])
    # a log axis with no positive value raises at layout time (the NLP MPC has no samples: all NaN)
    ax_ess.set(ylabel="effective sample size", yscale="log" if np.any(ess > 0) else "linear")
    axes[2, 1].axhline(1.0, color="k", ls="--", lw=0.8)
    # the plant's combined Magic Formula exceeds the friction circle by up to ~10 % (docs/plant.md)
    axes[2, 1].text(0.01, 0.02, "plant MF may exceed 1 by ~10 % (docs/plant.md)",
                    transform=axes[2, 1].transAxes, fontsize=7, color="0.3")
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{results[0].summary['scenario']} (dotted: obstacle revealed)", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_compare(results: list[RunResult], scenario: Scenario, path: Path) -> Path:
    """Executed paths of several controllers in one road picture, plus their mode weights."""
    plt = pyplot()
    fig = plt.figure(figsize=(12, 6.5))
    ax = fig.add_subplot(2, 1, 1)
    draw_road(ax, scenario, s_max=max(drawn_road_m(r.trace) for r in results))
    draw_obstacle_motion(ax, scenario, max(float(r.trace["t_s"][-1]) for r in results))
    for res in results:
        s = res.summary
        label = (f"{s['controller']}: {'success' if s['success'] else 'FAIL'} ({s['end']}), clearance "
                 f"{_metres(s['min_clearance_m'])}, solve {s['solve_ms']['mean']:.1f} ms")
        ax.plot(res.trace["x_m"], res.trace["y_m"], color=CONTROLLER_COLOURS.get(s["controller"]), lw=2,
                label=label)
    ax.set(xlabel="X [m]", ylabel="Y [m]", title=scenario.name)
    # the paths plus 6 m on each side: occluders (buildings tens of metres off the road) would otherwise
    # set the scale and squash the road and the paths into a sliver; the axis only ever shrinks
    y_lo = min(float(r.trace["y_m"].min()) for r in results) - 6.0
    y_hi = max(float(r.trace["y_m"].max()) for r in results) + 6.0
    lo, hi = ax.get_ylim()
    ax.set_ylim(max(lo, y_lo), min(hi, y_hi))
    ax.legend(fontsize=8, loc="upper left")
    mm = [r for r in results if r.summary["controller"] == "mmppi"]
    ax2 = fig.add_subplot(2, 1, 2)
    if mm:
        tr = mm[0].trace
        for m in MODES:
            ax2.plot(tr["t_s"], tr[f"w_{m}"], color=MODE_COLOURS[m], label=m)
        active = tr["modes_active"] > 0
        ax2.fill_between(tr["t_s"], 0, 1, where=active, color="0.9", step="mid", label="modes active")
        if "mode_relief" in tr:  # traces written before the field existed lack it
            relief = tr["mode_relief"] > 0
            ax2.fill_between(tr["t_s"], 0, 1, where=relief, facecolor="none", edgecolor="0.35",
                             hatch="//", lw=0, alpha=0.35, step="mid",
                             label="mode cost variants (obstacle on path)")
        ax2.set(xlabel="t [s]", ylabel="MMPPI mode share of the weight", ylim=(-0.05, 1.05))
        ax2.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_optimality(results: list[RunResult], path: Path) -> Path | None:
    """Per control step: each checked run's plan cost and the NLP optimum from the same state (log scale),
    and the relative gap (`scenarios.optimality`). None when no run was checked."""
    checked = [r for r in results if "nlp_optimum" in r.trace]
    if not checked:
        return None
    plt = pyplot()
    fig, (ax, ax_gap) = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True)
    for res in checked:
        tr, s = res.trace, res.summary
        colour = CONTROLLER_COLOURS.get(s["controller"])
        ax.plot(tr["t_s"], tr["plan_cost_smooth"], color=colour, label=f"{s['controller']} plan")
        ax.plot(tr["t_s"], tr["nlp_optimum"], color=colour, ls="--",
                label=f"NLP optimum from {s['controller']}'s state")
        a, b = tr["plan_cost_smooth"], tr["nlp_optimum"]
        gap = (a - b) / np.maximum(np.abs(b), 1.0)
        opt = s.get("optimality") or {}
        med = opt.get("gap_median")
        label = f"{s['controller']}: median {100 * med:.1f} %" if med is not None else s["controller"]
        ax_gap.plot(tr["t_s"], 100 * gap, color=colour, label=label)
        if "reveal_s" in res.events:
            for a_ in (ax, ax_gap):
                a_.axvline(res.events["reveal_s"], color=colour, ls=":", lw=0.8)
    ax.set(ylabel="smooth cost of the plan", yscale="log",
           title="plan cost against the converged NLP optimum from the same state, every control step")
    ax.legend(fontsize=8)
    ax_gap.set(xlabel="t [s]", ylabel="gap (J_plan - J_nlp) / max(|J_nlp|, 1) [%]", yscale="symlog")
    ax_gap.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def save_figure(fig, path: Path) -> Path:
    """Write `fig` to `path` (folders made) at the figures' resolution and close it."""
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
