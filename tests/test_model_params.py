"""Parameter dataclasses: defaults, validation naming the field, TOML round trip, layout of p."""

import numpy as np
import pytest

from model import CostWeights, Limits, ParamLayout, ReferencePath, VehicleParams, load_toml, save_toml


def test_defaults_are_valid_and_sourced_numbers():
    veh = VehicleParams()
    assert veh.mass_kg == pytest.approx(1093.3)
    assert veh.wheelbase_m == pytest.approx(2.579)
    # cornering stiffness = 21.92 F_z at the static axle loads (CommonRoad p_ky1)
    fz_front = veh.mass_kg * 9.81 * veh.lr_m / veh.wheelbase_m
    assert veh.cornering_stiffness_front_npr == pytest.approx(21.92 * fz_front, rel=2e-3)
    assert Limits().friction_safety == 0.95


@pytest.mark.parametrize(
    "cls, field, value",
    [
        (VehicleParams, "mass_kg", -1.0),
        (VehicleParams, "mu", 0.0),
        (VehicleParams, "lf_m", -0.1),
        (VehicleParams, "brake_split_front", 1.5),
        (VehicleParams, "mass_kg", float("nan")),
        (Limits, "min_accel_mps2", 5.0),
        (Limits, "max_steer_rad", 0.0),
        (Limits, "friction_safety", 1.2),
        (CostWeights, "obstacle", -3.0),
    ],
)
def test_invalid_values_name_field_and_value(cls, field, value):
    with pytest.raises(ValueError, match=field) as err:
        cls(**{field: value})
    assert str(value) in str(err.value) or "finite" in str(err.value)


def test_wheelbase_must_be_positive():
    with pytest.raises(ValueError, match="lf_m"):
        VehicleParams(lf_m=0.0, lr_m=0.0)


def test_non_number_rejected():
    with pytest.raises(ValueError, match="mass_kg"):
        VehicleParams(mass_kg="heavy")


def test_toml_round_trip(tmp_path):
    veh, lim, w = VehicleParams(mu=0.4), Limits(max_jerk_mps3=12.0), CostWeights(contour=3.0)
    path = tmp_path / "car.toml"
    save_toml(path, vehicle=veh, limits=lim, weights=w, with_mu=True)
    loaded = load_toml(path)
    assert loaded["vehicle"] == veh and loaded["limits"] == lim and loaded["weights"] == w


def test_toml_leaves_the_road_friction_out_unless_asked(tmp_path):
    # a vehicle file with mu fixes the controller's friction belief on every road (scenarios warn about it)
    path = tmp_path / "car.toml"
    save_toml(path, vehicle=VehicleParams(mu=0.4, mass_kg=1200.0))
    assert "mu" not in path.read_text().split()
    loaded = load_toml(path)["vehicle"]
    assert loaded.mass_kg == 1200.0 and loaded.mu == VehicleParams().mu


def test_toml_unknown_field_and_table(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle]\nmass = 1000.0\n")
    with pytest.raises(ValueError, match="mass"):
        load_toml(bad)
    bad.write_text("[engine]\npower = 1.0\n")
    with pytest.raises(ValueError, match="engine"):
        load_toml(bad)


def test_layout_blocks_are_contiguous_and_pack_places_values():
    layout = ParamLayout(n_obstacles=3, n_path_segments=2)
    p = layout.pack(vehicle=VehicleParams(mu=0.3), obstacles=[[10, 1, -2, 0, 0.5]], v_ref_mps=16.7)
    assert p.shape == (layout.size,)
    assert p[layout.slice("vehicle")][VehicleParams.field_names().index("mu")] == 0.3
    obs = p[layout.slice("obstacles")].reshape(3, 6)
    np.testing.assert_array_equal(obs[0], [10, 1, -2, 0, 0.5, 1])
    assert np.all(obs[1:] == 0)  # inactive slots
    assert p[layout.slice("reference")][0] == 16.7
    ends = [layout.slice(b).stop for b, _ in layout.blocks]
    assert ends[-1] == layout.size and ends == sorted(ends)


def test_layout_errors_state_expected_layout():
    layout = ParamLayout(n_obstacles=1)
    with pytest.raises(ValueError, match=rf"expected \({layout.size},\)") as err:
        layout.check(np.zeros(5))
    assert "obstacles[" in str(err.value)
    with pytest.raises(ValueError, match="slots"):
        layout.pack(obstacles=[[0, 0, 0, 0, 1], [1, 1, 0, 0, 1]])
    with pytest.raises(ValueError, match="segments"):
        layout.pack(path=ReferencePath.from_pieces([(10, 0)] * 5))


def test_layout_table_in_the_docs_matches_the_code():
    from pathlib import Path

    layout = ParamLayout()
    doc = (Path(__file__).parents[1] / "docs" / "model.md").read_text()
    for name, size in layout.blocks[:5]:  # the fixed-size blocks
        assert f"| `{name}` | {size} |" in doc, name
