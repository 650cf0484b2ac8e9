"""The controller's prediction-model parameters, taken from the plant vehicle (nothing tuned per scenario).

The prediction model (`model.VehicleParams`) gets the plant's mass, yaw inertia, axle positions, CoG
height, drag and body size (the one source of the ego's size in a scenario: its collision circles, its
road-edge corners, the perception's front bumper and the metrics all derive from it), the axle cornering
stiffnesses *identified* from quasi-steady circular driving of the plant (`mmppi identify`, as the paper
does; shipped as `scenarios/data/vehicles/identified.toml`, which a test checks against a fresh
identification), and the scenario's road friction. `slope_vehicle` is the earlier default, kept for
comparison (`--vehicle plant-slope`): the stiffnesses copied from the slope dF_y/d alpha at alpha = 0 of the
plant's Magic-Formula tyre at the static loads (two tyres per axle). A plant other than the default car
gets its slope (the shipped identification is of the default car). The rest (brake and drive splits) keep
`VehicleParams` defaults: the plant is rear-wheel drive like the default, and its ABS-controlled brakes are
what the default's ideal EBD approximates.
"""

from __future__ import annotations

import dataclasses
import tomllib
from functools import cache
from pathlib import Path

from model.params import VehicleParams
from scenarios.plant_params import PlantParams

#: the identified stiffnesses of the default plant car (`mmppi identify` with its defaults)
IDENTIFIED_FILE = Path(__file__).with_name("data") / "vehicles" / "identified.toml"

_SLOPE_STEP_RAD = 1e-5


def axle_cornering_stiffness_npr(plant: PlantParams) -> tuple[float, float]:
    """(C_f, C_r) [N/rad] of the plant's axles at static load, from its tyre model's slope at alpha = 0."""
    from scenarios.tyre_mf import MagicFormula

    tyre = MagicFormula.from_params(plant.tyre)
    stiffness = []
    for axle_load in plant.chassis.static_axle_loads_n:
        fz = 0.5 * axle_load
        fy_plus = tyre.forces_scalar(0.0, _SLOPE_STEP_RAD, fz, 1.0)[1]
        fy_minus = tyre.forces_scalar(0.0, -_SLOPE_STEP_RAD, fz, 1.0)[1]
        stiffness.append(2.0 * abs(fy_plus - fy_minus) / (2 * _SLOPE_STEP_RAD))
    return stiffness[0], stiffness[1]


@cache
def identified_stiffness_npr() -> tuple[float, float]:
    """(C_f, C_r) [N/rad] of the shipped identification (`IDENTIFIED_FILE`)."""
    vehicle = tomllib.loads(IDENTIFIED_FILE.read_text())["vehicle"]
    return float(vehicle["cornering_stiffness_front_npr"]), float(vehicle["cornering_stiffness_rear_npr"])


@cache
def prediction_vehicle(mu: float, plant: PlantParams | None = None) -> VehicleParams:
    """`VehicleParams` of the prediction model (the default) for the plant vehicle on a road of friction mu:
    the plant car's body with the identified stiffnesses (module docstring)."""
    base = slope_vehicle(mu, plant)
    if plant is not None and plant != PlantParams():
        return base
    c_f, c_r = identified_stiffness_npr()
    return dataclasses.replace(base, cornering_stiffness_front_npr=c_f, cornering_stiffness_rear_npr=c_r)


@cache
def slope_vehicle(mu: float, plant: PlantParams | None = None) -> VehicleParams:
    """The prediction model with the stiffnesses copied from the plant tyre's slope at zero slip
    (`--vehicle plant-slope`; the default before the identification)."""
    plant = plant or PlantParams()
    ch = plant.chassis
    c_f, c_r = axle_cornering_stiffness_npr(plant)
    return VehicleParams(mass_kg=ch.mass_kg, yaw_inertia_kgm2=ch.yaw_inertia_kgm2, lf_m=ch.lf_m, lr_m=ch.lr_m,
                         cog_height_m=ch.cog_height_m, cornering_stiffness_front_npr=c_f,
                         cornering_stiffness_rear_npr=c_r, mu=mu, drag_coeff_kgpm=ch.drag_coeff_kgpm,
                         body_length_m=ch.length_m, body_width_m=ch.width_m,
                         body_centre_ahead_of_cog_m=ch.body_centre_ahead_of_cog_m)
