"""The `mmppi` command line end to end (small sample counts so it stays fast)."""

import json

import pytest

from scenarios.cli import main


def test_scenarios_and_info(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert "dlc-ttc2.0" in out and "occlusion" in out and "curve" in out
    assert main(["info"]) == 0
    assert "p has" in capsys.readouterr().out


def test_codegen_check_passes():
    assert main(["codegen", "--check"]) == 0


def test_run_and_compare_write_their_files(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "curve", "--samples", "64", "--speed", "15", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "curve" and summary["samples"] == 64
    assert (out / "snapshots.png").stat().st_size > 10_000 and (out / "trace.npz").exists()
    cmp_dir = tmp_path / "cmp"
    assert main(["compare", "curve", "--controllers", "mmppi,mppi", "--samples", "64", "--speed", "15",
                 "--out", str(cmp_dir)]) == 0
    assert (cmp_dir / "compare.png").exists() and (cmp_dir / "mppi" / "summary.json").exists()
    assert (cmp_dir / "optimality.png").exists()  # each sampling plan against the NLP optimum
    opt = json.loads((cmp_dir / "mmppi" / "summary.json").read_text())["optimality"]
    assert opt["steps"] > 0 and opt["solved"] > 0 and opt["gap_median"] is not None
    assert "->" in capsys.readouterr().out  # the result line of each run is printed


def test_compare_runs_a_scenario_not_revealed_by_ttc(tmp_path):
    # compare used to pass the scenario's own reveal TTC on as an override, which a scenario revealed by
    # sight refuses: `mmppi compare occlusion`, and so `make demo`, failed
    out = tmp_path / "cmp"
    argv = ["-q", "compare", "occlusion", "--controllers", "mppi", "--samples", "64", "--out", str(out)]
    assert main(argv) == 0
    assert json.loads((out / "mppi" / "summary.json").read_text())["scenario"] == "occlusion"


def test_results_on_stdout_progress_on_stderr_and_quiet_silences_it(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "curve", "--samples", "64", "--speed", "15", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "->" in cap.out and "wrote" not in cap.out  # the result line; the notes go to stderr
    assert "t = " in cap.err and "wrote" in cap.err
    assert main(["-q", "run", "curve", "--samples", "64", "--speed", "15", "--out", str(out)]) == 0
    cap = capsys.readouterr()
    assert "->" in cap.out and cap.err == ""
    assert main(["-v", "-q", "scenarios"]) == 2


def test_bad_input_is_a_clear_error(capsys):
    assert main(["run", "no-such-scenario"]) == 2
    assert "unknown scenario" in capsys.readouterr().err
    assert main(["run", "curve", "--mu", "-1"]) == 2
    assert "--mu" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["run", "curve", "--controller", "pid"])


def test_bench_controller_step_json(capsys):
    assert main(["bench", "--controller", "mmppi", "--samples", "256", "--repeats", "3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["results"][0]["name"].startswith("mmppi-c") and report["results"][0]["median_ms"] > 0


def test_a_bench_step_that_falls_back_is_an_error_row_and_the_rows_stream(capsys, tmp_path, monkeypatch):
    # a step that raised fell back to braking and was timed as a fast, valid step
    from mmppi.controller import MultiModalMPPI

    def fail(self, *args, **kwargs):
        raise RuntimeError("kernel broken")

    monkeypatch.setattr(MultiModalMPPI, "_step", fail)
    rows = tmp_path / "rows.jsonl"
    assert main(["bench", "--controller", "sampling", "--backend", "c", "--samples", "256", "--repeats", "3",
                 "--json", "--jsonl", str(rows)]) == 0
    report = {r["name"]: r for r in json.loads(capsys.readouterr().out)["results"]}
    assert "kernel broken" in report["mmppi-c-float32-step"]["error"]
    assert report["mmppi-c-float32-step"]["fallback_steps"] == 8
    assert "error" not in report["mppi-c-float32-step"] and "error" not in report["c-float32"]
    streamed = [json.loads(line) for line in rows.read_text().splitlines()]
    assert [r["name"] for r in streamed[:2]] == ["c-float32", "c-float64"]
    assert "mppi-c-float32-step" in {r["name"] for r in streamed}
    assert streamed[1]["slower_than_c_float32"] > 1.0  # streamed with its ratio, as in the report


def test_every_flag_has_a_help_text_and_controller_flags_have_both_spellings():
    import argparse

    from scenarios.cli import build_parser

    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in subs.choices.items():
        for action in sub._actions:
            if action.option_strings and action.dest != "help":
                assert action.help, f"mmppi {name} {action.option_strings[0]} has no help"
            if "--controllers" in action.option_strings or ("--controller" in action.option_strings
                                                            and name != "bench"):
                assert {"--controller", "--controllers"} <= set(action.option_strings), (name, action)


def test_default_folders_keep_a_built_in_name_whole_and_take_a_file_s_stem():
    from scenarios.cli import _folder_name

    assert _folder_name("dlc-ttc2.0") == "dlc-ttc2.0"  # Path.stem would cut it to "dlc-ttc2"
    assert _folder_name("examples/curve_oncoming.xml") == "curve_oncoming"
    assert _folder_name("my/road.TOML") == "road"


def test_path_slots_are_checked_per_controller_against_its_own_settings():
    from mmppi.nlp import NLPSettings
    from mmppi.settings import MPPISettings
    from scenarios import catalog
    from scenarios.cli import _check_slots

    curve = catalog.load("curve")  # 3 pieces
    _check_slots(curve, ["mmppi", "nlp"], None, None)  # the defaults (4) hold it
    _check_slots(curve, ["mmppi"], MPPISettings(n_path_segments=3), NLPSettings(n_path_segments=2))
    with pytest.raises(ValueError, match=r"nlp has n_path_segments = 2 .*--setting n_path_segments=3, or .*"
                                         r"\[nlp\] table of --settings or --nlp-settings"):
        _check_slots(curve, ["mppi", "nlp"], MPPISettings(n_path_segments=3),
                          NLPSettings(n_path_segments=2))


def test_an_obstacle_cut_into_circles_needs_a_slot_for_each():
    import dataclasses

    from mmppi.settings import MPPISettings
    from scenarios import catalog
    from scenarios.cli import _check_slots
    from scenarios.world import Obstacle

    base = catalog.load("dlc-ttc2.0")
    three = [Obstacle(f"o{i}", 50.0 + 10 * i, 3.5) for i in range(3)]
    _check_slots(dataclasses.replace(base, obstacles=tuple(three)), ["mmppi"], None, None)  # ranked, as ever
    car = Obstacle("car", 60.0, 3.5, length_m=4.5, width_m=1.8, circles=3)
    cut = dataclasses.replace(base, obstacles=(car,))
    with pytest.raises(ValueError, match=r"3 circles but mmppi has n_obstacles = 2 .*--setting n_obstacl"):
        _check_slots(cut, ["mmppi"], None, None)
    _check_slots(cut, ["mmppi"], MPPISettings(n_obstacles=3), None)


def test_a_controller_without_obstacle_slots_is_noted_not_refused(caplog):
    import dataclasses

    from mmppi.settings import MPPISettings
    from scenarios import catalog
    from scenarios.cli import _check_slots
    from scenarios.world import Obstacle

    base = catalog.load("dlc-ttc2.0")
    car = Obstacle("car", 60.0, 3.5, length_m=4.5, width_m=1.8, circles=3)
    for scenario in (base, dataclasses.replace(base, obstacles=(car,))):
        caplog.clear()
        _check_slots(scenario, ["mppi"], MPPISettings(n_obstacles=0), None)
        assert f"mppi has n_obstacles = 0: it sees none of {scenario.name}'s" in caplog.text
    caplog.clear()
    _check_slots(base, ["mppi"], None, None)
    assert "n_obstacles" not in caplog.text


def test_a_belief_only_friction_fault_goes_with_mu():
    from scenarios.cli import _faults

    assert _faults(["mu_estimate=1.0"], 0.8).mu_estimate == 1.0  # road 0.8 (--mu), belief 1.0
    with pytest.raises(ValueError, match="both set the road's friction"):
        _faults(["road_mu=0.5"], 0.8)
