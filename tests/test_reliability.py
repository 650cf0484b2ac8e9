"""Issue 10's defects, one test each (plant, build cache and scenario files have their own test files):
no wrong success, bad input rejected where it enters, the controller never raises inside the loop, the CLI
answers with one line and an exit code."""

import json
import logging
import math
import os
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mmppi.controller import MPPI, MultiModalMPPI
from mmppi.evaluator import rollout_evaluator
from mmppi.modes import MODES
from mmppi.settings import MPPISettings
from model.vehicle import NX, State
from scenarios import catalog
from scenarios import closed_loop as cl
from scenarios.campaign import run_campaign
from scenarios.cli import main
from scenarios.runner import json_safe, write_json_atomic, write_run


def ego(vx=20.0):
    x = np.zeros(NX)
    x[State.VX] = vx
    return x


def test_a_clearance_that_cannot_be_computed_makes_the_run_invalid_never_a_success(monkeypatch):
    # defect 1: a NaN clearance kept min(inf, nan) = inf and the run reported SUCCESS
    monkeypatch.setattr(cl, "clearance_m", lambda *a, **k: math.nan)
    scenario = catalog.load("dlc-ttc2.0").with_overrides(speed_mps=10.0)
    s = cl.run_closed_loop(scenario, "mppi", samples=64).summary
    assert s["valid"] is False and s["success"] is False and "NaN" in s["invalid_reason"]


def test_no_obstacles_runs_and_writes_figures_then_the_summary(tmp_path):
    # defect 2: without obstacles the figures crashed after summary.json said success
    scenario = catalog.load("curve")
    empty = type(scenario)(**{**scenario.__dict__, "obstacles": ()})
    res = cl.run_closed_loop(empty.with_overrides(speed_mps=12.0), "mppi", samples=64)
    write_run(res, empty, tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["min_clearance_m"] is None and (tmp_path / "run" / "snapshots.png").exists()


def test_a_crash_while_writing_figures_leaves_no_summary(tmp_path, monkeypatch):
    import scenarios.runner as runner

    scenario = catalog.load("curve").with_overrides(speed_mps=12.0)
    res = cl.run_closed_loop(scenario, "mppi", samples=64)
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "summary.json").write_text('{"success": true}')  # an older run's
    monkeypatch.setattr(runner, "plot_snapshots", lambda *a, **k: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        write_run(res, scenario, tmp_path / "run")
    assert not (tmp_path / "run" / "summary.json").exists()


def test_summary_is_strict_json_with_non_finite_values_as_null(tmp_path):
    # defect 9: summary.json could contain NaN, which is not JSON
    path = write_json_atomic(tmp_path / "s.json", {"a": math.nan, "b": {"c": math.inf, "d": 1.0},
                                                   "e": [np.float32(2.0), -math.inf]})
    data = json.loads(path.read_text())  # strict: the stdlib parser accepts NaN, so check the text too
    assert "NaN" not in path.read_text() and "Infinity" not in path.read_text()
    assert data["a"] is None and data["b"] == {"c": None, "d": 1.0} and data["e"] == [2.0, None]
    assert sorted(data["non_finite"]) == ["a", "b.c", "e[1]"]
    assert json_safe({"x": 1}) == {"x": 1}
    old = os.umask(0o002)  # a shared group folder's umask: the file must follow it, not mkstemp's 0600
    try:
        path = write_json_atomic(tmp_path / "t.json", {"a": 1})
        plain = tmp_path / "plain.txt"
        plain.write_text("x")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == plain.stat().st_mode & 0o777 == 0o664


def test_an_interrupted_campaign_leaves_no_stale_table(tmp_path, monkeypatch):
    # defect 9: new summaries sat under a stale results.md
    (tmp_path / "results.md").write_text("| stale |")
    import scenarios.sweep as sweep

    def boom(cell, spec):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep, "run_cell", boom)
    with pytest.raises(KeyboardInterrupt):
        run_campaign(tmp_path, ("curve",), ("mppi",), seeds=1, samples=64)
    assert not (tmp_path / "results.md").exists()


def test_a_campaign_writes_summaries_and_the_table(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="mmppi"):
        rows = run_campaign(tmp_path, ("curve",), ("mppi",), seeds=1, samples=64)
    assert len(rows) == 1 and (tmp_path / "curve" / "mppi" / "seed0" / "summary.json").exists()
    table = (tmp_path / "results.md").read_text()
    assert "| curve | mppi | " in table
    s = rows[0]
    # the real-time table: runs, fallback steps, unconverged steps, dropped plans, solve mean / worst p99 /
    # worst max
    assert (f"| curve | mppi | 1 | {s['fallback_steps']} | 0 | 0 | {s['solve_ms']['mean']:.1f} / "
            f"{s['solve_ms']['p99']:.1f} / {s['solve_ms']['max']:.1f} |") in table
    assert (tmp_path / "sweep" / "runs.parquet").exists()  # a campaign is a sweep over seeds
    assert "[1/1] curve" in caplog.text  # the progress line, through the "mmppi" logger (stderr in the CLI)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="mmppi"):
        again = run_campaign(tmp_path, ("curve",), ("mppi",), seeds=1, samples=64)  # resumes: nothing reruns
    assert again == rows and "[1/1]" not in caplog.text


@pytest.mark.parametrize("row", [[30.0, np.nan, 0.0, 0.0, 1.0], [np.inf, 0.0, 0.0, 0.0, 1.0],
                                 [30.0, 0.0, 0.0, 0.0, -1.0]])
def test_a_bad_obstacle_row_is_dropped_with_one_warning(row):
    # defect 4: a non-finite obstacle row raised ValueError inside step()
    ctl = MultiModalMPPI(MPPISettings(samples=256), v_ref_mps=20.0)
    good = [45.0, 0.0, 0.0, 0.0, 1.0]
    with pytest.warns(UserWarning, match="dropping 1 perceived obstacle"):
        plan = ctl.step(ego(), [row, good])
    assert not plan.fallback and np.all(np.isfinite(plan.u_plan))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ctl.step(ego(), [row, good])  # once only


def test_an_error_inside_a_step_gives_the_flagged_fallback():
    class Broken:  # a real evaluator (sizes, buffers) whose every call fails
        def __init__(self, ev):
            self.ev = ev

        def __getattr__(self, name):
            return getattr(self.ev, name)

        def __call__(self, *a, **k):
            raise RuntimeError("device lost")

    ctl = MPPI(MPPISettings(samples=64), evaluator=Broken(rollout_evaluator("c", "float32", 50)))
    with pytest.warns(UserWarning, match="device lost"):
        plan = ctl.step(ego(), [])
    assert plan.fallback and "RuntimeError: device lost" in plan.status and plan.u_applied[1] < 0


def test_work_that_would_exhaust_memory_is_refused_with_its_size():
    # defect 7: --samples 10000000 allocated > 12.5 GiB, then failed after 49 s
    with pytest.raises(ValueError, match=r"GiB"):
        MPPISettings(samples=10_000_000)
    with pytest.raises(ValueError, match="horizon"):
        MPPISettings(horizon=100_000)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(split=st.lists(st.sampled_from([0.0, 0.1, 0.5, 1.0]), min_size=3, max_size=3),
       combination=st.sampled_from(["paper", "nominal-reroll"]), rule=st.sampled_from(["fixed", "spread"]),
       dcpa_gate=st.booleans(), vx=st.floats(-5.0, 45.0), y=st.floats(-3.0, 6.0), psi=st.floats(-3.2, 3.2),
       delta=st.floats(-0.6, 0.6), ax=st.floats(-12.0, 5.0),
       obstacles=st.lists(st.tuples(st.floats(-50, 120), st.floats(-10, 10), st.floats(-20, 20),
                                    st.floats(-20, 20), st.floats(0.0, 3.0)), max_size=4))
def test_every_valid_setting_runs_with_any_state_and_obstacles(split, combination, rule, dcpa_gate, vx, y,
                                                               psi, delta, ax, obstacles):
    s = MPPISettings(samples=64, mode_split=(1.0, *split), combination=combination, temperature_rule=rule,
                     dcpa_gate=dcpa_gate)
    x = ego(vx)
    x[State.Y], x[State.PSI], x[State.DELTA], x[State.AX] = y, psi, delta, ax
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plan = MultiModalMPPI(s, v_ref_mps=20.0).step(x, obstacles)
    assert plan.u_plan.shape == (50, 2) and np.all(np.isfinite(plan.u_applied))
    assert not plan.fallback or plan.status
    assert sum(m.weight for m in plan.modes) == pytest.approx(1.0) or plan.fallback
    assert {m.name for m in plan.modes} <= set(MODES) or plan.fallback


def test_cli_errors_are_one_line_with_an_exit_code(tmp_path, capsys):
    # defect 6: only ValueError was caught; --out onto an existing file failed after the whole run
    target = tmp_path / "a-file"
    target.write_text("")
    assert main(["run", "curve", "--samples", "64", "--out", str(target)]) == 2
    err = capsys.readouterr().err
    assert "exists and is not a directory" in err and "Traceback" not in err and err.count("\n") == 1
    assert main(["run", "curve", "--speed", "inf"]) == 2
    assert "speed" in capsys.readouterr().err
    assert main(["campaign", "--seeds", "1", "--scenarios", "curve", "--setting", "tempreature=3",
                 "--out", str(tmp_path / "c")]) == 2
    assert "tempreature" in capsys.readouterr().err


#: (argv, part of the message) of bad command lines that fail first in one line with exit 2 (also the
#: source of RELIABILITY.md's table, tools/reliability.py); {file}: an existing file, {dir}: a temp folder
CLI_BAD = [
    (["run", "occlusion", "--ttc", "1.5"], "not by TTC"),  # was run silently without the TTC
    (["run", "curve", "--seed", "-1"], "--seed -1"),
    (["run", "curve", "--nlp-settings", "nope.toml"], "nope.toml: no such file"),
    (["run", "curve", "--out", "{file}/sub"], "is a file, not a folder"),
    (["identify", "--out", "{file}/car.toml"], "is a file, not a folder"),  # was after the 13 s fit
    (["codegen", "--out", "{file}"], "exists and is not a directory"),
    (["sweep", "--scenario", "curve", "--samples", "4", "--out", "{dir}/s"], "samples = 4"),  # was a worker
    (["campaign", "--scenarios", "curve", "--samples", "4", "--out", "{dir}/c"], "samples = 4"),  # traceback
    (["bench", "--repeats", "0"], "--repeats 0"),
    (["bench", "--samples", "-3"], "--samples -3"),
    (["run", "curve", "--samples", "4", "--out", "{dir}/s"], "--samples 4"),  # was after the run's header
    (["compare", "occlusion", "--ttc", "1.5", "--out", "{dir}/c"], "not by TTC"),  # was after its folder
    (["plot-campaign", "{dir}"], "not a campaign folder"),
    # a review on 2026-12-18: a period below 1 ms froze the plant; a too-small path-slot count made every
    # step a braking fallback (counted a success); --mu was replaced by the fault's friction unsaid;
    # repeated sweep values ran twice; export wrote into a folder's name or XML under .toml
    (["run", "curve", "--setting", "dt_s=0.0004", "--out", "{dir}/s"], "multiple of the plant's 1 ms step"),
    (["run", "curve", "--setting", "n_path_segments=1", "--out", "{dir}/s"],
     "mmppi has n_path_segments = 1 slots"),
    (["run", "curve", "--mu", "0.8", "--fault", "mu-overestimate", "--out", "{dir}/s"],
     "both set the road's friction"),
    (["sweep", "--scenario", "curve", "--mu", "0.8,0.8", "--out", "{dir}/s"], "0.8 given more than once"),
    (["export", "curve", "{dir}"], "is a folder"),
    (["export", "curve", "{dir}/c.toml"], "name the file *.xml"),
    (["animate", "{broken}"], "cannot be read"),  # was "mmppi: error: Expecting value ..." or "'scenario'"
]


@pytest.mark.parametrize("argv, message", CLI_BAD)
def test_cli_bad_input_fails_first_in_one_line_with_exit_2(argv, message, tmp_path, capsys):
    (tmp_path / "a-file").write_text("")
    broken = tmp_path / "broken-run"  # a run folder with a truncated summary.json
    broken.mkdir()
    (broken / "summary.json").write_text('{"scenario": ')
    (broken / "trace.npz").write_bytes(b"")
    argv = [a.format(file=tmp_path / "a-file", dir=tmp_path, broken=broken) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1, err
    assert not (tmp_path / "s").exists() and not (tmp_path / "c").exists()


def test_cli_cuda_without_a_gpu_is_an_environment_problem(tmp_path, capsys):
    from codegen.backend_cuda import CudaUnavailableError, require_cupy

    try:
        require_cupy()
        pytest.skip("a GPU is present")
    except CudaUnavailableError:
        pass
    assert main(["run", "curve", "--backend", "cuda", "--out", str(tmp_path / "r")]) == 3
    assert main(["bench", "--backend", "cuda", "--controller", "rollout"]) == 3
    err = capsys.readouterr().err
    assert err.count("--backend c runs on the CPU") == 2 and "internal error" not in err, err


def test_cli_environment_problems_exit_3_with_a_hint(tmp_path, capsys, monkeypatch):
    import codegen.build as build

    def no_compiler():
        raise build.CompilerNotFoundError("C compiler 'gcc' not found")

    from mmppi import evaluator

    evaluator.rollout_evaluator.cache_clear()
    monkeypatch.setattr(build, "find_cc", no_compiler)
    monkeypatch.setenv("MMPPI_CACHE_DIR", str(tmp_path / "cache"))
    assert main(["run", "curve", "--samples", "64", "--out", str(tmp_path / "r")]) == 3
    err = capsys.readouterr().err
    assert "--backend casadi" in err and "Traceback" not in err
    evaluator.rollout_evaluator.cache_clear()
    with pytest.raises(build.CompilerNotFoundError):
        main(["--debug", "run", "curve", "--samples", "64", "--out", str(tmp_path / "r")])
    evaluator.rollout_evaluator.cache_clear()


def test_faults_parse_presets_and_pairs_and_reject_bad_ones(tmp_path):
    from scenarios.faults import PRESETS, Faults

    f = Faults.parse(["late-reveal", "actuator_delay_s=0.1", "state_noise=true"])
    assert f.active == {"reveal_delay_s": 0.15, "actuator_delay_s": 0.1, "state_noise": True}
    assert Faults.parse(["mu-overestimate"]).active == {"road_mu": 0.5, "mu_estimate": 1.0}
    assert set(PRESETS) >= {"dropout", "overrun", "slow-steering", "mu-underestimate"}
    for bad, match in ((["nope"], "preset"), (["dropout_s=-1"], "dropout_s"), (["speed=3"], "unknown fault"),
                       (["steer_rate_scale=abc"], "not a number")):
        with pytest.raises(ValueError, match=match):
            Faults.parse(bad)
    text = (catalog.DATA_DIR / "curve.toml").read_text()
    (tmp_path / "f.toml").write_text(text + "\n[faults]\ndropout_s = 0.2\n")
    assert catalog.load(str(tmp_path / "f.toml")).faults.dropout_s == 0.2
    (tmp_path / "g.toml").write_text(text + "\n[faults]\ndropuot_s = 0.2\n")
    with pytest.raises(ValueError, match="dropuot_s"):
        catalog.load(str(tmp_path / "g.toml"))


def test_a_fault_flag_at_its_nominal_value_switches_a_scenario_files_fault_off(tmp_path):
    # `--fault dropout_s=0` was dropped as "no fault", so the file's dropout stayed on
    from scenarios.faults import Faults

    (tmp_path / "f.toml").write_text((catalog.DATA_DIR / "curve.toml").read_text()
                                     + "\n[faults]\ndropout_s = 0.2\nstate_noise = true\n")
    scenario = catalog.load(str(tmp_path / "f.toml"))
    off = Faults.parse(["dropout_s=0"])
    assert off == Faults() and off.changes == {"dropout_s": 0.0}
    assert scenario.faults.merged(**off.changes).active == {"state_noise": True}
    assert scenario.faults.merged(**Faults.parse(["mu-overestimate"]).changes).dropout_s == 0.2


def test_a_campaign_with_a_fault_flag_runs_and_records_it(tmp_path):
    # the Faults' `given` set was not JSON: every campaign (faults or not) failed writing sweep.json
    import json

    from scenarios.cli import main
    from scenarios.faults import Faults
    from scenarios.sweep import SweepSpec

    (tmp_path / "noisy.toml").write_text((catalog.DATA_DIR / "curve.toml").read_text()
                                         + "\n[faults]\nstate_noise = true\n")
    noisy = str(tmp_path / "noisy.toml")
    # a file's state noise switched off: the NLP is deterministic again and runs its first seed only
    off = SweepSpec((noisy,), seeds=3, controllers=("nlp",), faults=Faults.parse(["state_noise=false"]))
    assert len(off.cells()) == 1 and len(SweepSpec((noisy,), seeds=3, controllers=("nlp",)).cells()) == 3
    out = tmp_path / "camp"
    assert main(["campaign", "--scenarios", noisy, "--seeds", "1", "--controllers", "mppi", "--samples", "48",
                 "--fault", "state_noise=false", "--out", str(out)]) == 0
    assert json.loads((out / "sweep" / "sweep.json").read_text())["faults"]["given"] == ["state_noise"]
    assert "faults {'state_noise': False}" in (out / "results.md").read_text()
    summary = json.loads(next(out.rglob("summary.json")).read_text())
    assert summary["faults"] == {}  # the file's noise is off


def _faulty_run(**faults):
    import dataclasses

    from scenarios.faults import Faults

    scenario = dataclasses.replace(catalog.load("dlc-ttc2.0").with_overrides(speed_mps=15.0), duration_s=6.5)
    return cl.run_closed_loop(scenario, "mppi", samples=512, seed=1, faults=Faults(**faults))


def test_perception_faults_hide_the_obstacles_as_stated():
    nominal, late = _faulty_run(), _faulty_run(reveal_delay_s=0.15)
    assert late.summary["faults"] == {"reveal_delay_s": 0.15}
    assert late.events["reveal_s"] - nominal.events["reveal_s"] == pytest.approx(0.15, abs=0.051)
    drop = _faulty_run(dropout_s=0.2)
    seen = drop.trace["n_perceived"][drop.reveal_step:drop.reveal_step + 7]
    assert seen[0] == 2 and np.all(seen[1:5] == 0) and seen[5] == 2  # seen, unseen for 0.2 s, seen again


def test_actuator_overrun_noise_and_friction_faults_are_applied_and_recorded():
    delayed = _faulty_run(actuator_delay_s=0.1, steer_rate_scale=0.5)
    assert delayed.summary["faults"] == {"actuator_delay_s": 0.1, "steer_rate_scale": 0.5}
    over = _faulty_run(overrun_at_reveal=True)
    assert over.events["overrun_s"] == pytest.approx(over.events["reveal_s"])
    a, b = _faulty_run(state_noise=True), _faulty_run(state_noise=True)
    np.testing.assert_array_equal(a.trace["x_m"], b.trace["x_m"])  # seeded
    assert not np.array_equal(a.trace["x_m"], _faulty_run().trace["x_m"])
    wrong_mu = _faulty_run(road_mu=0.5, mu_estimate=1.0)
    assert wrong_mu.summary["mu"] == 0.5
