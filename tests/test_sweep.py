"""Sweeps: the grid and its checks, a 2-worker Dask sweep killed half-way and resumed, the success maps."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from scenarios.sweep import SweepSpec, done_cells, parse_values

ROOT = Path(__file__).resolve().parents[1]


def test_values_parse_ranges_and_lists():
    assert parse_values("1.4:2.2:0.2", "ttc") == (1.4, 1.6, 1.8, 2.0, 2.2)
    assert parse_values("0.3,0.5,1", "mu") == (0.3, 0.5, 1.0)
    assert parse_values(None, "mu") == ()
    for bad in ("2:1:0.1", "1:2:0", "1:2", "a,b", "1,inf"):
        with pytest.raises(ValueError, match="--ttc"):
            parse_values(bad, "ttc")


def test_spec_checks_everything_before_running():
    SweepSpec(("dlc-ttc2.0",), ttc_s=(1.4, 2.2), mu=(0.4, 1.0)).check()
    cases = [
        (dict(scenarios=("nope",)), "unknown scenario"),
        (dict(scenarios=("occlusion",), ttc_s=(1.8,)), "not by TTC"),
        (dict(scenarios=("dlc-ttc2.0",), controllers=("mmppi", "lqr")), "unknown controller"),
        (dict(scenarios=("dlc-ttc2.0",), mu=(-1.0,)), "--mu"),
        (dict(scenarios=("dlc-ttc2.0",), seeds=0), "--seeds"),
        (dict(scenarios=("dlc-ttc2.0",), ttc_s=tuple(np.linspace(1, 3, 400)),
              mu=tuple(np.linspace(0.3, 1, 300))), "cells"),
        (dict(scenarios=()), "at least one"),
    ]
    for fields, message in cases:
        with pytest.raises(ValueError, match=message):
            SweepSpec(**fields).check()


def test_cells_cover_the_grid_with_stable_ids():
    spec = SweepSpec(("dlc-ttc2.0", "dlc-low-mu"), ttc_s=(1.6, 2.0), mu=(0.5, 1.0), seeds=3,
                     controllers=("mmppi", "mppi"))
    cells = spec.cells()
    assert len(cells) == spec.n_cells == 2 * 2 * 2 * 3 * 2
    assert len({c["cell_id"] for c in cells}) == len(cells)
    assert [c["cell_id"] for c in cells] == [c["cell_id"] for c in spec.cells()]
    other = SweepSpec(spec.scenarios, spec.ttc_s, spec.mu, seeds=3, samples=512)
    assert cells[0]["cell_id"] != other.cells()[0]["cell_id"]  # the sample count decides the result too


SWEEP = ["sweep", "--scenario", "dlc-low-mu", "--ttc", "1.8,2.0", "--mu", "0.7,1.0", "--controllers", "mppi",
         "--samples", "256", "--workers", "2"]


@pytest.mark.slow
def test_killed_sweep_resumes_with_one_row_per_cell(tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "scenarios.cli", *SWEEP, "--out", str(out)]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and len(done_cells(out)) < 1 and proc.poll() is None:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)  # the client, the scheduler and both workers, mid-sweep
    proc.wait()
    first = len(done_cells(out))
    assert 1 <= first < 4, f"{first} cells finished before the kill"
    rerun = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert f"4 cells, {first} already done" in rerun.stderr  # progress goes to stderr (the CLI log)
    import pandas as pd

    df = pd.read_parquet(out / "runs.parquet")
    assert len(df) == 4 and df["cell_id"].nunique() == 4
    assert sorted(zip(df["ttc_s"], df["mu"], strict=True)) == [(1.8, 0.7), (1.8, 1.0), (2.0, 0.7), (2.0, 1.0)]
    for column in ("success", "min_clearance_m", "solve_mean_ms", "mode_share_max_prior", "cpu", "commit",
                   "version", "started_utc"):
        assert column in df.columns, column
    assert len(pd.read_csv(out / "runs.csv")) == 4
    spec = json.loads((out / "sweep.json").read_text())
    assert spec["scenarios"] == ["dlc-low-mu"] and spec["samples"] == 256


def test_success_maps_from_a_table(tmp_path):
    import pandas as pd

    from scenarios.sweep_figures import grid, plot_sweep, wilson

    rows = []
    for ctl, bias in (("mmppi", 0.2), ("mppi", 0.0)):
        for ttc in (1.4, 1.8, 2.2):
            for mu in (0.4, 1.0):
                for seed in range(5):
                    ok = seed < round(5 * min(1.0, (ttc - 1.2) / 1.0 * mu + bias))
                    rows.append({"controller": ctl, "ttc_used_s": ttc, "mu_used": mu, "speed_used_mps": 27.8,
                                 "seed": seed, "success": ok, "min_clearance_m": 1.0 if ok else -0.1})
    pd.DataFrame(rows).to_csv(tmp_path / "runs.csv", index=False)
    written = plot_sweep(tmp_path)
    assert [p.name for p in written] == ["success.png", "difference.png", "clearance.png"]
    assert all(p.stat().st_size > 10_000 for p in written)
    xs, ys, rate, k, n = grid(pd.DataFrame(rows)[lambda d: d.controller == "mppi"], "ttc_used_s", "mu_used")
    assert list(xs) == [1.4, 1.8, 2.2] and list(ys) == [0.4, 1.0] and n.sum() == 30
    assert np.allclose(rate, k / n)
    lo, hi = wilson(5, 5)
    assert abs(lo - 0.5655) < 1e-3 and hi == 1.0
    with pytest.raises(ValueError, match="axis"):
        plot_sweep(tmp_path, x="banana", y="mu")


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_and_keeps_the_finished_cells(tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "scenarios.cli", *SWEEP, "--out", str(out)]
    # SIGINT back to its default in the child: a shell's background job (`pytest ... &`) ignores it, and a
    # Python started with SIGINT ignored never raises KeyboardInterrupt
    proc = subprocess.Popen(cmd, cwd=ROOT, env={**os.environ, "MPLBACKEND": "Agg"}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 240
    while time.time() < deadline and len(done_cells(out)) < 1 and proc.poll() is None:
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=90)
    assert proc.returncode == 130, output[-2000:]
    assert "interrupted:" in output and "rerun the same command to resume" in output
    assert 1 <= len(done_cells(out)) < 4


def test_a_cell_is_not_reused_after_its_scenario_file_changes(tmp_path):
    from scenarios import catalog

    path = tmp_path / "mine.toml"
    text = (catalog.DATA_DIR / "dlc-ttc2.0.toml").read_text()
    path.write_text(text.replace('name = "dlc-ttc2.0"', 'name = "mine"'))
    before = SweepSpec((str(path),)).cells()[0]["cell_id"]
    path.write_text(path.read_text().replace("mu = 1.0", "mu = 0.3", 1))
    assert catalog.load(str(path)).mu == 0.3
    assert SweepSpec((str(path),)).cells()[0]["cell_id"] != before


def test_two_scenario_files_of_one_name_and_a_seed_setting_are_refused(tmp_path):
    from scenarios import catalog

    copy = tmp_path / "copy.toml"
    copy.write_text((catalog.DATA_DIR / "dlc-ttc2.0.toml").read_text())
    with pytest.raises(ValueError, match="both named 'dlc-ttc2.0'"):
        SweepSpec(("dlc-ttc2.0", str(copy))).check()
    with pytest.raises(ValueError, match="seed"):
        SweepSpec(("dlc-ttc2.0",), overrides=(("seed", 7),)).check()


def test_the_table_leaves_out_cells_of_another_sweep_in_the_same_folder(tmp_path, caplog):
    import pandas as pd

    from scenarios.runner import write_json_atomic
    from scenarios.sweep import run_sweep

    spec = SweepSpec(("dlc-low-mu",), mu=(0.7, 1.0), controllers=("mppi",), samples=256)
    (tmp_path / "cells").mkdir()
    for cell in [*spec.cells(), {**spec.cells()[0], "cell_id": "0000000000000000"}]:  # one foreign cell
        write_json_atomic(tmp_path / "cells" / f"{cell['cell_id']}.json", {**cell, "success": True})
    run_sweep(spec, tmp_path, workers=0)  # every cell of the spec is done: nothing runs
    df = pd.read_parquet(tmp_path / "runs.parquet")
    assert sorted(df["cell_id"]) == sorted(c["cell_id"] for c in spec.cells())
    assert "1 cell file(s)" in caplog.text and "not of this sweep" in caplog.text


def test_the_deterministic_nlp_mpc_runs_one_seed_unless_state_noise_makes_seeds_differ():
    from scenarios.faults import Faults

    spec = SweepSpec(("dlc-ttc2.0",), seeds=3, controllers=("mmppi", "nlp"))
    assert sorted((c["controller"], c["seed"]) for c in spec.cells()) == [
        ("mmppi", 0), ("mmppi", 1), ("mmppi", 2), ("nlp", 0)]
    noisy = SweepSpec(("dlc-ttc2.0",), seeds=3, controllers=("nlp",), faults=Faults(state_noise=True))
    assert [c["seed"] for c in noisy.cells()] == [0, 1, 2]
