"""--vehicle and --settings: what the files change, their errors, the copies and records in a run."""

import json

import pytest

from scenarios.cli import main
from scenarios.user_files import load_settings_file, load_vehicle_file

VEHICLE = """
[vehicle]
mass_kg = 1500.0
mu = 0.6

[weights]
contour = 2.0
"""
SETTINGS = """
[mppi]
temperature = 30.0
samples = 128

[nlp]
solver = "sqp-rti"
"""


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_vehicle_file_changes_the_prediction_model_only_where_it_says(tmp_path):
    from scenarios.prediction_params import prediction_vehicle

    task = load_vehicle_file(write(tmp_path, "car.toml", VEHICLE))
    veh, plant = task.prediction_vehicle(1.0), prediction_vehicle(1.0)
    assert veh.mass_kg == 1500.0 and veh.mu == 0.6  # the file's belief of the friction
    assert veh.lf_m == plant.lf_m and veh.cornering_stiffness_front_npr == plant.cornering_stiffness_front_npr
    assert task.weights.contour == 2.0 and task.limits is None
    assert task.as_summary()["vehicle"] == {"mass_kg": 1500.0, "mu": 0.6}


def test_settings_file_wins_over_the_flags_except_the_seed(tmp_path):
    s = load_settings_file(write(tmp_path, "s.toml", SETTINGS))
    m = s.mppi_settings(backend="c", samples=2600, seed=7)
    assert m.temperature == 30.0 and m.samples == 128 and m.seed == 7 and m.backend == "c"
    assert s.nlp.solver == "sqp-rti"


@pytest.mark.parametrize("name, text, message", [
    ("v.toml", "[vehicle]\nmasss_kg = 1.0\n", r"\[vehicle\].*masss_kg"),
    ("v.toml", "[vehicle]\nmass_kg = -1.0\n", r"\[vehicle\].*mass_kg"),
    ("v.toml", "[car]\nmass_kg = 1.0\n", r"unknown table.*car"),
    ("v.toml", "mass_kg = 1500.0\n", r"mass_kg = 1500.0 at the top level.*\[vehicle\]"),
    ("v.toml", "[vehicle]\n[vehicle.tyre]\nc = 1\n", r"\[vehicle\] tyre: unknown table"),
    ("s.toml", "[mppi]\nseed = 3\n", r"\[mppi\] seed"),
    ("s.toml", "[mppi]\ntempreature = 3\n", r"\[mppi\].*tempreature"),
    ("s.toml", "[nlp]\nmax_iter = 0\n", r"NLPSettings.max_iter"),
    ("s.toml", "[mppi\n", r"not valid TOML"),
])
def test_bad_files_are_errors_naming_the_key(tmp_path, capsys, name, text, message):
    import re

    path = write(tmp_path, name, text)
    flag = "--vehicle" if name.startswith("v") else "--settings"
    assert main(["run", "dlc-low-mu", flag, str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(path) in err and re.search(message, err), err


def test_run_copies_and_records_the_files(tmp_path):
    car, settings = write(tmp_path, "car.toml", VEHICLE), write(tmp_path, "s.toml", SETTINGS)
    out = tmp_path / "run"
    assert main(["run", "dlc-low-mu", "--controller", "mppi", "--vehicle", str(car), "--settings",
                 str(settings), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples"] == 128  # the settings file's, not the --samples default
    assert summary["task_overrides"]["vehicle"] == {"mass_kg": 1500.0, "mu": 0.6}
    assert summary["task_overrides"]["weights"]["contour"] == 2.0
    files = summary["user_files"]
    assert set(files) == {"vehicle", "settings"} and len(files["vehicle"]["sha256"]) == 64
    assert (out / "vehicle.toml").read_text() == VEHICLE and (out / "settings.toml").read_text() == SETTINGS


def test_the_example_files_load():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "examples"
    task = load_vehicle_file(root / "vehicle.toml")
    assert task.prediction_vehicle(1.0).mass_kg == 1150.0 and task.limits.max_steer_rate_radps == 0.8
    s = load_settings_file(root / "settings.toml")
    assert s.mppi_settings("c", 2600, 0).samples == 2048 and s.nlp.solver == "sqp-rti"
    from mmppi.nlp import NLPSettings

    realtime = NLPSettings.from_toml(root / "nlp_realtime.toml")
    assert realtime.max_wall_time_s == 0.040 and realtime.unconverged == "best"


def test_vehicle_presets(tmp_path):
    from scenarios.plant_params import PlantParams
    from scenarios.prediction_params import (
        axle_cornering_stiffness_npr,
        identified_stiffness_npr,
        prediction_vehicle,
    )
    from scenarios.user_files import UserFiles

    assert UserFiles.load("identified", None).vehicle_path is None  # the default, nothing replaced
    default = prediction_vehicle(1.0)
    assert (default.cornering_stiffness_front_npr, default.cornering_stiffness_rear_npr) == \
        identified_stiffness_npr()
    slope = UserFiles.load("plant-slope", None)
    assert slope.vehicle_path.name == "plant-slope.toml"
    copied = dict(slope.task.vehicle)
    assert set(copied) == {"cornering_stiffness_front_npr", "cornering_stiffness_rear_npr"}
    # the shipped file is the slope of the plant tyre (to its 0.1 N/rad rounding)
    c_f, c_r = axle_cornering_stiffness_npr(PlantParams())
    assert abs(copied["cornering_stiffness_front_npr"] - c_f) < 0.1
    assert abs(copied["cornering_stiffness_rear_npr"] - c_r) < 0.1


def test_setting_flags_override_the_file_and_are_recorded(tmp_path):
    settings = write(tmp_path, "s.toml", SETTINGS)
    out = tmp_path / "run"
    assert main(["run", "curve", "--controller", "mmppi", "--settings", str(settings),
                 "--setting", "samples=48", "--setting", "mode_split=[1, 1, 1, 0]", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["samples"] == 48  # --setting over the file's 128
    assert summary["settings_overrides"] == {"temperature": 30.0, "samples": 48, "mode_split": [1, 1, 1, 0]}


@pytest.mark.parametrize("command", [
    ["run", "curve"],
    ["compare", "curve"],
    ["campaign", "--scenarios", "curve", "--seeds", "1"],
    ["sweep", "--scenario", "curve", "--seeds", "1"],
])
@pytest.mark.parametrize("setting, message", [
    ("seed=3", r"--setting seed: the seed is per run"),
    ("tempreature=3", r"--setting: unknown setting\(s\) \['tempreature'\]"),
    ("temperature=-1", r"temperature = -1: must be a finite number > 0"),
    ("temperature", r"expected KEY=VALUE"),
])
def test_bad_setting_flags_fail_before_anything_runs(tmp_path, capsys, command, setting, message):
    import re

    out = tmp_path / "out"
    assert main([*command, "--setting", setting, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(message, err), err
    assert not out.exists()


def test_a_vehicle_files_mu_and_a_friction_estimate_fault_conflict(tmp_path):
    from scenarios import catalog
    from scenarios.closed_loop import run_closed_loop
    from scenarios.faults import Faults
    from scenarios.user_files import UserFiles

    vehicle = tmp_path / "car.toml"
    vehicle.write_text("[vehicle]\nmu = 0.9\n")
    task = UserFiles.load(str(vehicle), None).task
    with pytest.raises(ValueError, match="mu_estimate = 0.5: use one"):  # the file's mu silently won
        run_closed_loop(catalog.load("dlc-ttc2.0"), "mppi", samples=64, task=task,
                        faults=Faults(mu_estimate=0.5))


@pytest.mark.parametrize("command", [["run", "dlc-low-mu"], ["compare", "dlc-low-mu"],
                                     ["campaign", "--scenarios", "dlc-low-mu", "--seeds", "1"]])
def test_the_commands_refuse_that_conflict_before_writing_anything(tmp_path, capsys, command):
    from scenarios.cli import main

    vehicle = tmp_path / "car.toml"
    vehicle.write_text("[vehicle]\nmu = 0.9\n")
    out = tmp_path / "out"
    assert main([*command, "--vehicle", str(vehicle), "--fault", "mu_estimate=0.5", "--out", str(out)]) == 2
    assert "use one" in capsys.readouterr().err and not out.exists()


def test_a_vehicle_file_that_sets_mu_says_so(tmp_path, caplog):
    # a vehicle file with mu = 1.0 (model.save_toml wrote it once): on a 0.7 road the controller then
    # silently believed 1.0
    import logging

    from scenarios.user_files import load_vehicle_file

    path = tmp_path / "saved.toml"
    path.write_text("[vehicle]\nmu = 1.0\nmass_kg = 1200.0\n")
    with caplog.at_level(logging.WARNING, logger="mmppi"):
        load_vehicle_file(path)
    assert "sets mu = 1.0" in caplog.text
    caplog.clear()
    path.write_text("[vehicle]\nmass_kg = 1200.0\n")
    with caplog.at_level(logging.WARNING, logger="mmppi"):
        load_vehicle_file(path)
    assert "mu" not in caplog.text


@pytest.mark.parametrize("command", [
    ["run", "curve"],
    ["campaign", "--scenarios", "curve", "--seeds", "1"],
    ["sweep", "--scenario", "curve", "--seeds", "1"],
])
@pytest.mark.parametrize("flags, message", [
    (["--samples", "64"], r"--samples 64 and --settings .*s.toml: \[mppi\] samples = 128 disagree"),
    (["--samples", "64", "--setting", "samples=32"], r"--samples 64 and --setting samples=32 disagree"),
    (["--backend", "casadi", "--setting", "backend=\"c\""], r"--backend casadi and --setting backend=c"),
])
def test_a_flag_and_a_settings_file_that_disagree_are_an_error(tmp_path, capsys, command, flags, message):
    # the file's samples silently beat --samples (and a campaign's header named the flag's K)
    import re

    out = tmp_path / "out"
    settings = write(tmp_path, "s.toml", SETTINGS)
    assert main([*command, "--settings", str(settings), *flags, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and re.search(message, err), err
    assert not out.exists()


def test_a_settings_files_samples_are_what_the_campaign_reports(tmp_path):
    settings = write(tmp_path, "s.toml", "[mppi]\nsamples = 48\n")
    out = tmp_path / "camp"
    assert main(["campaign", "--scenarios", "curve", "--seeds", "1", "--controllers", "mppi",
                 "--settings", str(settings), "--out", str(out)]) == 0
    assert "K = 48" in (out / "results.md").read_text()
    summary = json.loads(next(out.rglob("summary.json")).read_text())
    assert summary["samples"] == 48


def test_a_reused_run_folder_keeps_no_copy_of_a_file_this_run_did_not_use(tmp_path):
    settings = write(tmp_path, "s.toml", "[mppi]\ntemperature = 30.0\n")
    out = tmp_path / "run"
    args = ["run", "curve", "--controller", "mppi", "--samples", "48", "--out", str(out)]
    assert main([*args, "--settings", str(settings)]) == 0 and (out / "settings.toml").is_file()
    assert main(args) == 0
    assert not (out / "settings.toml").exists()  # it read as this run's settings


def test_a_rerun_from_the_folders_own_settings_copy_works(tmp_path):
    out = tmp_path / "run"
    args = ["run", "curve", "--controller", "mppi", "--samples", "48", "--out", str(out)]
    assert main([*args, "--settings", str(write(tmp_path, "s.toml", "[mppi]\ntemperature = 30.0\n"))]) == 0
    assert main([*args, "--settings", str(out / "settings.toml")]) == 0  # shutil.SameFileError before
    assert "temperature = 30.0" in (out / "settings.toml").read_text()
