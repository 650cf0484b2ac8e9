"""Animation of one closed-loop run (`mmppi animate RUN_DIR`, `mmppi run --animate`).

From the run's `summary.json` and `trace.npz` (nothing is re-simulated): per control step the road, the
obstacles (grey once perceived, pale before), the ego body, the sampled rollouts coloured by mode, the
plan and the path driven so far; below, the speed and the mode shares up to that time. Written as
`animation.gif` (matplotlib + Pillow) and, where ffmpeg is installed, `animation.mp4`.
"""

from __future__ import annotations

import json
import logging
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from mmppi.modes import MODES

log = logging.getLogger("mmppi")


def _scenario(summary: dict[str, Any], scenario: str | None, run_dir: Path) -> Any:
    """The run's scenario: `scenario` if given, else the built-in of its name, else the copy of the
    scenario file that `mmppi run` left in `run_dir`."""
    from scenarios import catalog
    from scenarios.runner import SCENARIO_COPY, SCENARIO_SUFFIXES

    copies = [c for c in (run_dir / f"{SCENARIO_COPY}{ext}" for ext in SCENARIO_SUFFIXES) if c.is_file()]
    name = scenario or (str(copies[0]) if copies and "scenario_file" in summary else summary["scenario"])
    try:
        base = catalog.load(name)
    except ValueError as err:
        raise ValueError(f"{err}; pass the scenario file the run used (mmppi animate RUN_DIR --scenario "
                         "FILE.toml)") from None
    ttc = summary.get("ttc_s") if base.reveal == "ttc" else None
    return base.with_overrides(summary.get("mu"), ttc, summary.get("initial_speed_mps"))


def animate_run(run_dir: Path, scenario: str | None = None, fps: float = 10.0, every: int = 1,
                mp4: bool = True) -> list[Path]:
    """Write the animation of the run in `run_dir`; the paths written (GIF first)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import animation

    from scenarios.figures import CONTROLLER_COLOURS, MODE_COLOURS, draw_road, drawn_road_m, road_centre_y
    from scenarios.prediction_params import prediction_vehicle
    from scenarios.world import body_corners_world

    run_dir = Path(run_dir)
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
        tr = dict(np.load(run_dir / "trace.npz"))
    except FileNotFoundError as err:
        raise ValueError(f"{run_dir}: not a run directory ({err.filename} missing; `mmppi run` writes "
                         "summary.json and trace.npz)") from None
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:  # broken JSON, a truncated npz
        raise ValueError(f"{run_dir}: summary.json or trace.npz cannot be read ({type(err).__name__}: "
                         f"{err}); rerun the run") from None
    missing = [k for k in ("scenario", "controller") if k not in summary]
    missing += [k for k in ("t_s", "x_m", "y_m", "vx_mps", "plans_xy") if k not in tr]
    if missing:
        raise ValueError(f"{run_dir}: summary.json / trace.npz lack {', '.join(missing)}: not a run of "
                         "`mmppi run`, or one of an older version; rerun the run")
    if every < 1 or not fps > 0:
        raise ValueError(f"every = {every}, fps = {fps}: must be >= 1 and > 0")
    scen = _scenario(summary, scenario, run_dir)
    body = prediction_vehicle(scen.mu)
    t, x, y = tr["t_s"], tr["x_m"], tr["y_m"]
    plans = tr["plans_xy"]
    rollouts = tr.get("rollouts_xy", np.zeros((len(t), 0, plans.shape[1], 2)))
    modes = tr.get("rollout_modes", np.zeros((len(t), 0), int))
    frames = list(range(0, len(t), every))

    fig = plt.figure(figsize=(11, 6.2))
    ax = fig.add_axes((0.06, 0.42, 0.92, 0.52))
    ax_v = fig.add_axes((0.06, 0.08, 0.42, 0.26))
    ax_w = fig.add_axes((0.56, 0.08, 0.42, 0.26))
    s_road = drawn_road_m(tr)
    draw_road(ax, scen, s_max=s_road)
    colour = CONTROLLER_COLOURS.get(summary["controller"], "k")
    ax_v.plot(t, tr["vx_mps"] * 3.6, color="0.8")
    ax_v.set(xlabel="t [s]", ylabel="speed [km/h]", xlim=(t[0], t[-1]))
    for m in MODES:
        ax_w.plot(t, tr[f"w_{m}"], color=MODE_COLOURS[m], alpha=0.2)
    ax_w.set(xlabel="t [s]", ylabel="mode share", xlim=(t[0], t[-1]), ylim=(-0.05, 1.05))
    ax.set(xlabel="X [m]", ylabel="Y [m]")
    legend = [plt.Line2D([], [], color=MODE_COLOURS[m], lw=2) for m in MODES]
    legend += [plt.Line2D([], [], color="k", lw=1.5), plt.Line2D([], [], color="m", lw=2.0)]
    ax.legend(legend, [f"rollouts: {m}" for m in MODES] + ["executed", "plan"], loc="upper left", fontsize=7,
              ncol=6)
    ax_w.legend([plt.Line2D([], [], color=MODE_COLOURS[m], lw=2) for m in MODES], list(MODES), fontsize=7,
                ncol=4, loc="upper right")
    # one frame per `every` control steps, shown for 1 / fps s: the playback speed against real time
    step_s = float(t[1] - t[0]) if len(t) > 1 else 0.0
    fig.suptitle(f"playback {fps * every * step_s:.2g}x real time", fontsize=8, x=0.98, ha="right")
    dynamic: list[Any] = []

    def draw(k: int) -> list[Any]:
        for artist in dynamic:
            artist.remove()
        dynamic.clear()
        seen = tr["n_perceived"][k] > 0 if "n_perceived" in tr else True
        for ob in (ob for ob in scen.obstacles if ob.present(t[k])):
            poly = ob.polygon(t[k])
            dynamic.extend(ax.fill(poly[:, 0], poly[:, 1], color="tab:gray" if seen else "0.85", zorder=3))
        for xy, m in zip(rollouts[k], modes[k], strict=True):
            if m >= 0:
                dynamic.extend(ax.plot(xy[:, 0], xy[:, 1], color=MODE_COLOURS[MODES[int(m)]], lw=0.5,
                                       alpha=0.4))
        dynamic.extend(ax.plot(x[: k + 1], y[: k + 1], "k-", lw=1.5))
        dynamic.extend(ax.plot(plans[k][:, 0], plans[k][:, 1], "m-", lw=2.0))
        corners = body_corners_world(x[k], y[k], tr["psi_rad"][k], body)
        d = corners - corners.mean(axis=0)
        corners = corners[np.argsort(np.arctan2(d[:, 1], d[:, 0]))]  # polygon order, not the corner list's
        dynamic.extend(ax.fill(corners[:, 0], corners[:, 1], color=colour, zorder=4))
        ax.set_xlim(x[k] - 25, x[k] + 75)
        y_mid = road_centre_y(scen, float(x[k]), float(y[k]), s_road)
        ax.set_ylim(y_mid - 9, y_mid + 9)
        ax.set_title(f"{summary['scenario']} - {summary['controller']}   t = {t[k]:.2f} s   "
                     f"v = {tr['vx_mps'][k] * 3.6:.0f} km/h   mode: {tr.get('selected', ['?'] * len(t))[k]}",
                     fontsize=10)
        dynamic.extend(ax_v.plot(t[: k + 1], tr["vx_mps"][: k + 1] * 3.6, color=colour))
        for m in MODES:
            dynamic.extend(ax_w.plot(t[: k + 1], tr[f"w_{m}"][: k + 1], color=MODE_COLOURS[m]))
        return dynamic

    anim = animation.FuncAnimation(fig, draw, frames=frames, blit=False)
    written = [run_dir / "animation.gif"]

    def progress(name: str) -> Any:
        step = max(1, len(frames) // 4)  # a line at each quarter: rendering takes tens of seconds
        return lambda i, n: log.info(f"  {name}: frame {i + 1}/{n}") if (i + 1) % step == 0 else None

    anim.save(written[0], writer=animation.PillowWriter(fps=fps), dpi=72, progress_callback=progress("gif"))
    if mp4 and animation.writers.is_available("ffmpeg"):
        written.append(run_dir / "animation.mp4")
        anim.save(written[1], writer=animation.FFMpegWriter(fps=fps), dpi=90,
                  progress_callback=progress("mp4"))
    plt.close(fig)
    return written


__all__ = ["animate_run"]
