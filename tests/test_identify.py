"""Tyre identification by quasi-steady circular driving of the plant: the fit, the steady-state curves of
the identified model against the plant's, the vehicle file, the command."""

import math

import numpy as np
import pytest

from scenarios.identify import curve_errors, fiala, identify, write_vehicle_toml
from scenarios.user_files import load_vehicle_file


@pytest.fixture(scope="module")
def identified():
    return identify((1.0, 0.5))


def test_fiala_matches_the_model_tyre():
    import casadi as ca

    from model.tyre import fiala_lateral_force

    a = ca.SX.sym("a")
    f = ca.Function("f", [a], [fiala_lateral_force(a, 1e5, 4000.0)])
    for alpha in np.linspace(-0.3, 0.3, 13):
        # the model's sign convention is F = -C alpha for its alpha = -(ours)
        assert abs(float(f(-alpha)) - float(fiala(np.array(alpha), 1e5, 4000.0))) < 1e-9


def test_identified_model_reproduces_the_plant_steady_state(identified):
    ident, runs = identified
    assert {m.mu for m in runs} == {1.0, 0.5} and all(len(m.ay_mps2) > 100 for m in runs)
    assert 8.0 < max(m.ay_mps2.max() for m in runs) < 10.0  # the ramp reached the friction limit
    for stiffness in (ident.cornering_stiffness_front_npr, ident.cornering_stiffness_rear_npr):
        assert 5e4 < stiffness < 2.5e5
    assert ident.rms_rel_front < 0.04 and ident.rms_rel_rear < 0.02
    errors = curve_errors(ident, runs)
    # stated errors (docs/model.md), with the road's mu in the model: measured 0.69 / 0.15 m/s^2 a_y RMS and
    # 0.42 / 0.33 deg sideslip RMS at mu 1.0 / 0.5
    assert errors[1.0]["identified"]["ay_rms"] < 0.8 and errors[0.5]["identified"]["ay_rms"] < 0.25
    for mu in (1.0, 0.5):
        e, copied = errors[mu]["identified"], errors[mu]["plant-slope"]
        assert e["beta_rms_deg"] < 0.5, e
        assert e["ay_rms"] < copied["ay_rms"] and e["beta_rms_deg"] < copied["beta_rms_deg"]


def test_vehicle_file_round_trip(identified, tmp_path):
    ident, _ = identified
    path = write_vehicle_toml(tmp_path / "car.toml", ident, 15.0, 0.5)
    task = load_vehicle_file(path)
    veh = task.prediction_vehicle(0.5)
    assert math.isclose(veh.cornering_stiffness_front_npr, ident.cornering_stiffness_front_npr, rel_tol=1e-6)
    assert veh.mu == 0.5  # the road's friction: the file sets none


def test_identify_command_errors(capsys, tmp_path):
    from scenarios.cli import main

    assert main(["identify", "--mu", "5"]) == 2
    assert "--mu" in capsys.readouterr().err
    # at 4 m/s the kinematic sideslip ends the ramp at 0.16 mu g: no peak friction can be fitted from that
    assert main(["identify", "--speed", "4", "--mu", "1", "--out", str(tmp_path / "car.toml")]) == 2
    err = capsys.readouterr().err
    assert "0.16 mu g" in err and "use a higher --speed" in err and not (tmp_path / "car.toml").exists()


def test_the_shipped_identified_vehicle_is_what_identify_writes(identified, tmp_path):
    from scenarios.prediction_params import IDENTIFIED_FILE

    ident, _ = identified
    fresh = write_vehicle_toml(tmp_path / "car.toml", ident, 15.0, 0.5).read_text()
    assert IDENTIFIED_FILE.read_text() == fresh, (
        "scenarios/data/vehicles/identified.toml is stale: run `mmppi identify --out "
        "scenarios/data/vehicles/identified.toml`")
