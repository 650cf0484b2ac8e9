"""A campaign folder shows only what its table counts: reused folders, interrupted and concurrent runs,
code without git, settings shared with the NLP MPC, and the notes on runs the simulation ended."""

import json

import pandas as pd
import pytest

from scenarios import sweep
from scenarios.campaign import failure_notes, run_campaign

SMALL = dict(scenarios=("dlc-ttc2.0",), controllers=("mppi",))


def _summary(folder, seed):
    return json.loads((folder / "dlc-ttc2.0" / "mppi" / f"seed{seed}" / "summary.json").read_text())


@pytest.mark.slow
def test_a_reused_folder_holds_only_this_campaigns_summaries(tmp_path):
    out = tmp_path / "c"
    run_campaign(out, seeds=2, samples=32, **SMALL)
    run_campaign(out, seeds=1, samples=48, **SMALL)
    assert _summary(out, 0)["samples"] == 48  # was the other campaign's K = 32 run next to a K = 48 table
    assert not (out / "dlc-ttc2.0" / "mppi" / "seed1").exists()
    assert "Produced by: 1 run(s); code " in (out / "results.md").read_text()
    run_campaign(out, seeds=2, samples=32, **SMALL)  # both reused from the cells: their summaries return
    assert [_summary(out, s)["samples"] for s in (0, 1)] == [32, 32]


@pytest.mark.slow
def test_an_interrupted_campaign_shows_only_its_reused_runs(tmp_path, monkeypatch):
    out = tmp_path / "c"
    run_campaign(out, seeds=2, samples=32, **SMALL)

    def interrupted(cell, spec):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "run_cell", interrupted)
    with pytest.raises(KeyboardInterrupt):  # another K: nothing reused, cut short before its first run
        run_campaign(out, seeds=2, samples=48, **SMALL)
    assert not list(out.glob("*/*/seed*/summary.json"))  # the K = 32 runs were left beside it
    with pytest.raises(KeyboardInterrupt):  # the first campaign again, with one more seed: two reused
        run_campaign(out, seeds=3, samples=32, **SMALL)
    assert [_summary(out, s)["samples"] for s in (0, 1)] == [32, 32]
    assert not (out / "dlc-ttc2.0" / "mppi" / "seed2").exists()


def test_a_failed_run_leaves_no_older_summary_in_its_folder(tmp_path, monkeypatch):
    from scenarios import runner

    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text('{"success": true}')

    def broken(*args, **kwargs):
        raise RuntimeError("CuPy missing")

    monkeypatch.setattr(runner, "run_closed_loop", broken)
    with pytest.raises(RuntimeError):
        runner.run_one("curve", "mppi", samples=32, out_dir=out, verbose=False)
    assert not (out / "summary.json").exists()


def test_an_interrupted_sweep_leaves_no_old_table(tmp_path, monkeypatch):
    spec = sweep.SweepSpec(("dlc-ttc2.0",), seeds=1, controllers=("mppi",), samples=32)
    (tmp_path / "runs.csv").write_text("an older sweep's table\n")

    def interrupted(cell, spec):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "run_cell", interrupted)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(spec, tmp_path, workers=0)
    assert not (tmp_path / "runs.csv").exists()  # compare_runs would have read the old one as this one


def test_without_git_the_code_itself_is_the_version(monkeypatch):
    monkeypatch.setattr(sweep, "git_commit", lambda: None)
    version = sweep.code_version()
    assert version.startswith("nogit-") and version == f"nogit-{sweep.source_digest()}"


def test_settings_every_controller_has_reach_the_nlp_in_campaigns_too():
    from scenarios.cli import with_shared_settings

    assert with_shared_settings(None, {"temperature": 30}) is None
    nlp = with_shared_settings(None, {"horizon": 30, "dt_s": 0.1, "temperature": 30})
    assert (nlp.horizon, nlp.dt_s) == (30, 0.1)


def test_runs_the_simulation_ended_are_named_under_the_table():
    rows = [{"scenario": "dlc-ttc2.0", "controller": "mmppi", "seed": 3, "end": "plant_failure",
             "valid": True},
            {"scenario": "occlusion", "controller": "mppi", "seed": 1, "end": "goal", "valid": False},
            {"scenario": "occlusion", "controller": "mppi", "seed": 2, "end": "goal", "valid": True}]
    notes = failure_notes(rows)
    assert "1 run(s) ended in a plant failure** and count as failures above: dlc-ttc2.0 mmppi seed 3" in notes
    assert "1 run(s) are invalid** and count as failures above: occlusion mppi seed 1" in notes
    assert failure_notes(rows[2:]) == ""


def test_plot_sweep_refuses_to_pool_scenarios(tmp_path):
    from scenarios.sweep_figures import plot_sweep

    rows = [{"scenario": s, "controller": "mppi", "ttc_used_s": 1.8, "mu_used": m, "speed_used_mps": 27.8,
             "seed": 0, "success": True, "min_clearance_m": 1.0} for s in ("dlc-ttc2.0", "dlc-ttc1.7")
            for m in (0.5, 1.0)]
    pd.DataFrame(rows).to_csv(tmp_path / "runs.csv", index=False)
    with pytest.raises(ValueError, match="2 scenarios"):
        plot_sweep(tmp_path)


def test_a_campaign_into_a_folder_another_process_writes_is_refused_first(tmp_path):
    import subprocess
    import sys
    import time

    from scenarios.cli import main

    out = tmp_path / "busy"
    out.mkdir()
    (out / "results.md").write_text("campaign A's table\n")
    (out / "settings.toml").write_text("[mppi]\ntemperature = 20.0\n")
    other = tmp_path / "b.toml"
    other.write_text("[mppi]\ntemperature = 99.0\n")
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from pathlib import Path; "
                               "from scenarios.sweep import folder_lock\n"
                               f"with folder_lock(Path({str(out)!r})):\n print('held', flush=True); "
                               "time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        t0 = time.time()
        assert main(["campaign", "--out", str(out), "--seeds", "1", "--controllers", "mppi", "--scenarios",
                     "dlc-ttc2.0", "--samples", "32", "--settings", str(other)]) == 2
        assert time.time() - t0 < 30
    finally:
        holder.kill()
    # nothing of A's changed: its settings copy (provenance) and its table
    assert "20.0" in (out / "settings.toml").read_text()
    assert (out / "results.md").read_text() == "campaign A's table\n"


def test_code_installed_inside_another_repository_is_not_that_repositorys_commit(monkeypatch):
    real = sweep._git

    def other_repo(*args):
        return "/somewhere/else\n" if args[:2] == ("rev-parse", "--show-toplevel") else real(*args)

    monkeypatch.setattr(sweep, "_git", other_repo)
    assert sweep.git_commit() is None and sweep.code_version().startswith("nogit-")


def test_the_settings_files_mppi_table_does_not_set_the_nlps(tmp_path):
    from scenarios import cli
    from scenarios.user_files import UserFiles

    f = tmp_path / "s.toml"
    f.write_text("[mppi]\nhorizon = 30\n\n[nlp]\nhorizon = 20\n")
    args = cli.build_parser().parse_args(["run", "dlc-ttc2.0", "--controller", "nlp", "--settings", str(f)])
    mppi, nlp, _ = cli._settings_for(args, UserFiles.load(None, str(f)), sampling=False)
    assert (mppi.horizon, nlp.horizon) == (30, 20)
    args = cli.build_parser().parse_args(["run", "dlc-ttc2.0", "--controller", "nlp", "--settings", str(f),
                                          "--setting", "horizon=25"])
    mppi, nlp, _ = cli._settings_for(args, UserFiles.load(None, str(f)), sampling=False)
    assert (mppi.horizon, nlp.horizon) == (25, 25)  # the command line sets both
