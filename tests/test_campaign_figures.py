"""The campaign's tracks and figures: what a cell keeps of its run; one picture of all runs per scenario."""

import json
import logging
import shutil

import numpy as np
import pytest

from scenarios.campaign import run_campaign
from scenarios.campaign_figures import _has_modes, failure_point, plot_campaign, plot_campaign_dir
from scenarios.cli import main
from scenarios.sweep import compact_track, done_cells


def test_a_track_keeps_the_figure_channels_rounded_and_nothing_else():
    trace = {"t_s": np.array([0.0, 0.05]), "x_m": np.array([1.23456, 2.0]), "y_m": np.zeros(2),
             "vx_mps": np.array([27.777, 27.7]), "vy_mps": np.zeros(2), "w_prior": np.array([1.0, 0.12345]),
             "w_brake": np.array([0.0, 0.87655]), "psi_rad": np.zeros(2)}
    track = compact_track(trace)
    assert track["x_m"] == [1.23, 2.0] and track["vx_mps"] == [27.78, 27.7]
    assert track["w_prior"] == [1.0, 0.123] and track["w_brake"] == [0.0, 0.877]
    assert "psi_rad" not in track and "w_accel" not in track  # not a figure channel; absent stays absent
    json.dumps(track)  # plain lists of floats


def test_a_failed_run_is_marked_where_it_first_failed():
    track = {"t_s": [0.0, 1.0, 2.0, 3.0], "x_m": [0.0, 10.0, 20.0, 30.0], "y_m": [0.0, 1.0, 2.0, 3.0]}
    run = {"track": track, "summary": {"events": {"reveal_s": 0.5, "off_road_s": 2.5, "collision_s": 1.5}}}
    assert failure_point(run) == (15.0, 1.5)  # the collision, the earlier of the two
    assert failure_point({"track": track, "summary": {"events": {"reveal_s": 0.5}}}) == (30.0, 3.0)  # timeout


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign")
    rows = run_campaign(out, ("dlc-ttc2.0",), ("mmppi", "mppi"), seeds=1, samples=64)
    return out, rows


def test_a_campaign_keeps_each_runs_track_and_draws_every_run(campaign):
    out, rows = campaign
    cells = list(done_cells(out / "sweep").values())
    assert len(cells) == 2
    for cell in cells:
        track = cell["track"]
        n = len(track["t_s"])
        assert n > 50 and all(len(v) == n for v in track.values())
        assert track["t_s"][-1] == pytest.approx(cell["summary"]["sim_time_s"], abs=0.06)
    by_ctl = {c["controller"]: c for c in cells}
    assert _has_modes([by_ctl["mmppi"]]) and not _has_modes([by_ctl["mppi"]])  # the baseline has no modes
    assert (out / "dlc-ttc2.0" / "campaign.png").stat().st_size > 10_000
    header = (out / "sweep" / "runs.csv").read_text().splitlines()[0].split(",")
    assert "track" not in header and "summary" not in header  # the table stays one row of scalars per run


def test_plot_campaign_redraws_and_says_what_it_cannot_draw(campaign, tmp_path, caplog):
    out, _ = campaign
    figure = out / "dlc-ttc2.0" / "campaign.png"
    figure.unlink()
    assert main(["plot-campaign", str(out)]) == 0 and figure.exists()
    cells = list(done_cells(out / "sweep").values())
    old = {k: v for k, v in cells[0].items() if k != "track"}  # a cell written before tracks were kept
    with caplog.at_level(logging.WARNING, logger="mmppi"):
        written = plot_campaign([old, cells[1]], tmp_path)
    assert "1 of 2 runs have no track" in caplog.text and len(written) == 1
    moved = {**cells[1], "scenario": str(tmp_path / "moved.toml")}  # a scenario file no longer there
    with caplog.at_level(logging.WARNING, logger="mmppi"):
        assert plot_campaign([moved], tmp_path) == []
    assert "moved.toml: no such scenario file; its 1 runs are not drawn" in caplog.text
    with pytest.raises(ValueError, match="not a campaign folder"):
        plot_campaign_dir(tmp_path / "nothing")
    assert main(["plot-campaign", str(tmp_path / "nothing")]) == 2


def test_plot_campaign_draws_the_campaign_of_its_table_only(campaign, tmp_path, caplog, monkeypatch):
    out, _ = campaign
    folder = tmp_path / "c"
    shutil.copytree(out, folder)
    cells = done_cells(folder / "sweep")
    foreign = {**next(iter(cells.values())), "cell_id": "0" * 16, "seed": 7}  # another grid's cell
    (folder / "sweep" / "cells" / f"{'0' * 16}.json").write_text(json.dumps(foreign))
    drawn = []
    import scenarios.campaign_figures as cf

    monkeypatch.setattr(cf, "plot_scenario_runs", lambda runs, scenario, path: drawn.extend(runs) or path)
    with caplog.at_level(logging.WARNING, logger="mmppi"):
        plot_campaign_dir(folder)
    assert sorted(r["cell_id"] for r in drawn) == sorted(cells)  # never the foreign one
    assert "1 cell files" in caplog.text and "are not drawn" in caplog.text
    for path in (folder / "sweep" / "cells").glob("*.json"):  # cells from before tracks were kept
        row = json.loads(path.read_text())
        row.pop("track")
        path.write_text(json.dumps(row))
    with pytest.raises(ValueError, match="no figure written"):
        plot_campaign_dir(folder)


def test_a_moving_obstacle_is_drawn_along_its_track_in_a_comparison(tmp_path):
    """compare.png drew a crossing car only where it was at the run's end (off the picture)."""
    import dataclasses

    from scenarios import catalog
    from scenarios.closed_loop import run_closed_loop
    from scenarios.figures import plot_compare, pyplot
    from scenarios.world import Obstacle

    base = catalog.load("dlc-ttc2.0").with_overrides(speed_mps=10.0)
    car = Obstacle("crossing", 60.0, 10.0, vy_mps=-5.0, length_m=4.5, width_m=1.8, heading_rad=-1.5708)
    scenario = dataclasses.replace(base, obstacles=(car,), duration_s=3.0)
    res = run_closed_loop(scenario, "mppi", samples=64)
    plt = pyplot()
    plot_compare([res], scenario, tmp_path / "compare.png")
    fig = plt.figure()
    ax = fig.add_subplot()
    from scenarios.figures import draw_obstacle_motion

    draw_obstacle_motion(ax, scenario, 3.0)
    assert len(ax.patches) >= 4 and len(ax.lines) == 1  # once a second from t = 0, and its dotted track
    plt.close(fig)
