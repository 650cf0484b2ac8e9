"""Typed, frozen, validated parameter sets of the prediction model and its cost (plain Python, no CasADi).

Three dataclasses, each a flat list of floats with the unit in the field name:

* `VehicleParams` -- the car (default: BMW 320i, vehicle 2 of the CommonRoad vehicle models [CR]);
* `Limits`        -- actuator and stability limits and safety distances used by the cost;
* `CostWeights`   -- one weight per cost term (`model.cost.TERMS`); a controller *mode* is one of these.

Every instance validates itself at construction and raises `ValueError` naming the field and the value.
They load from and save to TOML (`load_toml`, `save_toml`), one table per class.

[CR] M. Althoff, M. Koschi, S. Manzinger, "CommonRoad: Composable benchmarks for motion planning on roads",
     IEEE IV 2017; parameter file `parameters_vehicle2` (BMW 320i, from the DOT/ADAMS data set), values
     converted from imperial units: m = 74.91452 lb s^2/ft, a = 3.793293 ft, b = 4.667707 ft,
     I_z = 1321.416 lb ft s^2, h_cg = 1.886053 ft, l = 4.508 m, w = 1.610 m, T_sb = 0.66, T_se = 0,
     tyre p_ky1 = -21.92 (lateral stiffness K_y / F_z in the simplified Magic Formula of the package).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, TypeVar

GRAVITY_MPS2 = 9.81
#: Number of ego collision circles along the body (the obstacle term and the collision metric use them).
EGO_CIRCLES = 2

T = TypeVar("T", bound="_Params")


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


class _Params:
    """Shared behaviour: validation hook, ordered values, symbolic construction, TOML round trip."""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{type(self).__name__}.{f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{type(self).__name__}.{f.name} must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        self._validate()

    def _validate(self) -> None:  # overridden per class
        pass

    def _require(self, condition: bool, name: str, rule: str) -> None:
        if not condition:
            raise ValueError(f"{type(self).__name__}.{name} = {getattr(self, name)!r}: must be {rule}")

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return _field_names(cls)

    def values(self) -> tuple[float, ...]:
        """Field values in declaration order (the order of the flat parameter vector)."""
        return tuple(getattr(self, n) for n in self.field_names())

    @classmethod
    def symbolic(cls: type[T], values: Any) -> T:
        """An instance holding symbolic (CasADi) values, one per field, in declaration order.

        Skips validation: symbols have no numeric value. Used by `model.step` so that the model equations
        read `veh.mass_kg` whether the numbers are known or not.
        """
        names = cls.field_names()
        if len(values) != len(names):
            raise ValueError(f"{cls.__name__}.symbolic needs {len(names)} values, got {len(values)}")
        obj = object.__new__(cls)
        for name, value in zip(names, values, strict=True):
            object.__setattr__(obj, name, value)
        return obj

    def replace(self: T, **changes: float) -> T:
        """A validated copy with some fields changed (unknown names are an error)."""
        unknown = set(changes) - set(self.field_names())
        if unknown:
            raise ValueError(f"{type(self).__name__} has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    @classmethod
    def from_dict(cls: type[T], data: dict[str, Any]) -> T:
        unknown = set(data) - set(cls.field_names())
        if unknown:
            raise ValueError(f"{cls.__name__} has no field(s) {sorted(unknown)}; known: {cls.field_names()}")
        return cls(**data)

    def to_dict(self) -> dict[str, float]:
        return dict(zip(self.field_names(), self.values(), strict=True))


@dataclass(frozen=True)
class VehicleParams(_Params):
    """The car of the single-track prediction model. Defaults: BMW 320i of [CR] unless noted."""

    mass_kg: float = 1093.3  # [CR] m
    yaw_inertia_kgm2: float = 1791.6  # [CR] I_z
    lf_m: float = 1.156  # [CR] a: CoG to front axle
    lr_m: float = 1.423  # [CR] b: CoG to rear axle
    cog_height_m: float = 0.575  # [CR] h_cg
    # Linear cornering stiffness per axle: K_y = 21.92 F_z ([CR] p_ky1) at the static axle loads
    # F_zf = m g lr / L = 5917 N, F_zr = 4808 N. Proportional to load, so the linear understeer gradient
    # is ~0 (neutral steer); the load transfer in `model.tyre` changes that in braking and accelerating.
    cornering_stiffness_front_npr: float = 129_700.0
    cornering_stiffness_rear_npr: float = 105_400.0
    mu: float = 1.0  # road friction coefficient (dry asphalt); scenarios override
    # Aerodynamic drag F = c v^2 with c = rho cd A / 2 = 1.225 * 0.29 * 2.2 / 2 (E90-generation 3 series:
    # cd 0.29, frontal area ~2.2 m^2, manufacturer data).
    drag_coeff_kgpm: float = 0.39
    drive_split_front: float = 0.0  # [CR] T_se = 0: rear-wheel drive
    # Braking force split. A fixed front share b, blended with the load-proportional share
    # F_zf / (F_zf + F_zr) by `brake_ebd` (electronic brake-force distribution: 1 = ideal, both axles
    # reach their friction limit together, as ABS/EBD brake systems approximately achieve). The fixed
    # part: [CR]'s T_sb = 0.66 would lock the rear axle first above ~0.77 g; 0.75 is front-biased.
    brake_split_front: float = 0.75
    brake_ebd: float = 1.0
    # Ego body (the one source of the ego's size): [CR]'s l x w = 4.508 m x 1.610 m, its centre taken at the
    # CoG (`body_centre_ahead_of_cog_m` shifts it). The collision circles and the road-edge corners of the
    # cost are derived from it (`ego_circle_offsets_m`, `ego_radius_m`, `body_corners_m`).
    body_length_m: float = 4.508
    body_width_m: float = 1.610
    body_centre_ahead_of_cog_m: float = 0.0

    @property
    def wheelbase_m(self) -> float:
        return self.lf_m + self.lr_m

    @property
    def ego_circle_offsets_m(self) -> tuple[Any, ...]:
        """Longitudinal offsets from the CoG [m] of the `EGO_CIRCLES` collision circles (front first): the
        centres of equal slices of the body length, so the circles cover the body rectangle."""
        slice_m = self.body_length_m / EGO_CIRCLES
        rear = self.body_centre_ahead_of_cog_m - 0.5 * self.body_length_m
        return tuple(rear + (i + 0.5) * slice_m for i in reversed(range(EGO_CIRCLES)))

    @property
    def ego_radius_m(self) -> Any:
        """Radius [m] of the collision circles: the half-diagonal of one body slice (works on CasADi SX)."""
        return ((0.5 * self.body_length_m / EGO_CIRCLES) ** 2 + (0.5 * self.body_width_m) ** 2) ** 0.5

    @property
    def body_corners_m(self) -> tuple[tuple[Any, Any], ...]:
        """(longitudinal, lateral) body-frame positions [m] of the four body corners relative to the CoG."""
        front = self.body_centre_ahead_of_cog_m + 0.5 * self.body_length_m
        rear = self.body_centre_ahead_of_cog_m - 0.5 * self.body_length_m
        half = 0.5 * self.body_width_m
        return ((front, half), (front, -half), (rear, half), (rear, -half))

    def _validate(self) -> None:
        for name in ("mass_kg", "yaw_inertia_kgm2", "cornering_stiffness_front_npr",
                     "cornering_stiffness_rear_npr", "mu", "body_length_m", "body_width_m"):
            self._require(getattr(self, name) > 0, name, "> 0")
        for name in ("lf_m", "lr_m", "cog_height_m", "drag_coeff_kgpm"):
            self._require(getattr(self, name) >= 0, name, ">= 0")
        self._require(self.lf_m + self.lr_m > 0, "lf_m", "such that lf_m + lr_m > 0")
        for name in ("drive_split_front", "brake_split_front", "brake_ebd"):
            self._require(0 <= getattr(self, name) <= 1, name, "in [0, 1]")
        self._require(self.mu <= 3.0, "mu", "<= 3 (a road friction coefficient)")


@dataclass(frozen=True)
class Limits(_Params):
    """Actuator and stability limits (soft, via the indicator penalties of the cost) and safety distances."""

    max_steer_rad: float = 0.5  # road-wheel angle; ~29 deg, below [CR]'s mechanical 1.066 rad lock
    # Road-wheel steer rate ~57 deg/s: 900 deg/s at the hand wheel (steering robots / fast EPS) over a 16:1
    # ratio. [CR]'s 0.4 rad/s is a comfort value, too slow for an evasive manoeuvre.
    max_steer_rate_radps: float = 1.0
    max_accel_mps2: float = 3.0  # 125 kW 320i: ~3 m/s^2 is the drive limit around 50-100 km/h
    min_accel_mps2: float = -9.0  # full braking on dry asphalt (~0.92 g); low mu is the friction term's job
    max_jerk_mps3: float = 25.0  # brake pressure build-up ~0.35 s to full braking (ESP-class actuator)
    max_sideslip_rad: float = 0.14  # ~8 deg: beyond it a road car's yaw stability degrades quickly
    max_yaw_rate_radps: float = 1.0  # absolute cap; the cost also caps |r| at mu g / vx_s (vx_s: floored)
    min_speed_mps: float = 1.0  # below: the 'stop / low speed' penalty of the paper's cost
    friction_safety: float = 0.95  # axle |Fx| may use 95 % of mu Fz (the paper's safety factor)
    # obstacle penalty active when the circle gap is below this. The circles already over-cover the body
    # laterally by 0.58 m; 1.0 m leaves the centre of the adjacent 3.5 m lane free of penalty when passing
    # a 1.4 m obstacle (1.5 m made passing it cost as much as stopping, and the car crawled).
    safe_dist_obstacle_m: float = 1.0
    # road-edge penalty active when a body corner is closer to an edge than this; 0.6 m covers the plant's
    # overshoot of the predicted path in a limit swerve (0.3 m let 2 of 3 MMPPI runs clip the edge)
    safe_dist_edge_m: float = 0.6

    def _validate(self) -> None:
        for name in ("max_steer_rad", "max_steer_rate_radps", "max_accel_mps2", "max_jerk_mps3",
                     "max_sideslip_rad", "max_yaw_rate_radps", "safe_dist_obstacle_m", "safe_dist_edge_m"):
            self._require(getattr(self, name) > 0, name, "> 0")
        self._require(self.min_accel_mps2 < self.max_accel_mps2, "min_accel_mps2",
                      f"< max_accel_mps2 = {self.max_accel_mps2}")
        self._require(self.min_accel_mps2 < 0, "min_accel_mps2", "< 0 (a braking limit)")
        self._require(self.min_speed_mps >= 0, "min_speed_mps", ">= 0")
        self._require(0 < self.friction_safety <= 1, "friction_safety", "in (0, 1]")


@dataclass(frozen=True)
class CostWeights(_Params):
    """One weight per cost term of `model.cost` (the paper's q's). Every term is per step, summed over T.

    A controller mode (prior, braking, acceleration, evasive) is one instance of this class: a weight
    vector, not a copy of the cost. Defaults are this project's tuning (the paper does not publish its
    weights); they make a metre of lateral error cost about as much as 1 m/s of speed error, and any
    indicator violation or obstacle contact cost far more than tracking.
    """

    contour: float = 1.0  # contouring error^2 [1/m^2]
    lag: float = 1.0  # lag error^2 [1/m^2]
    # log-cosh of the speed error, split at the reference into its two one-sided halves (their sum is the
    # symmetric log cosh(vx - v_ref)), so a mode can drop the half that fights its analytical solution
    velocity_slow: float = 2.0  # log cosh(min(vx - v_ref, 0)) [s/m, ~linear per m/s below the reference]
    velocity_fast: float = 2.0  # log cosh(max(vx - v_ref, 0)) [s/m, ~linear per m/s above the reference]
    steer_rate: float = 5.0  # delta_rate^2 [s^2/rad^2]
    jerk: float = 0.02  # jerk^2 [s^6/m^2]
    steer_limit: float = 500.0  # indicator |delta| > max
    accel_limit: float = 500.0  # indicator ax outside [min, max]
    sideslip_limit: float = 500.0  # indicator |beta| > max
    yaw_rate_limit: float = 500.0  # indicator |r| > min(max, mu g / vx_s)
    friction_limit: float = 500.0  # indicator axle |Fx| > safety mu Fz (per axle, summed)
    low_speed: float = 200.0  # indicator vx < min speed
    obstacle: float = 2000.0  # (gap - D_safe)^2 inside the safety distance, per ego circle and obstacle
    # (gap - D_safe)^2 inside the safety distance, per body corner and edge; as heavy as the obstacle term
    # (leaving the road is as bad as a collision; 500 let 2 of 28 runs clip an edge in a swerve)
    road_edge: float = 2000.0

    def _validate(self) -> None:
        for name in self.field_names():
            self._require(getattr(self, name) >= 0, name, ">= 0")


PARAM_CLASSES: dict[str, type[_Params]] = {
    "vehicle": VehicleParams,
    "limits": Limits,
    "weights": CostWeights,
}


def load_toml(path: str | Path) -> dict[str, _Params]:
    """Read `[vehicle]`, `[limits]`, `[weights]` tables (each optional; missing fields keep defaults)."""
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    unknown = set(data) - set(PARAM_CLASSES)
    if unknown:
        raise ValueError(f"{path}: unknown table(s) {sorted(unknown)}; known: {sorted(PARAM_CLASSES)}")
    return {key: cls.from_dict(data.get(key, {})) for key, cls in PARAM_CLASSES.items()}


def save_toml(path: str | Path, *, with_mu: bool = False, **params: _Params) -> None:
    """Write each given parameter set as a TOML table named by its keyword (vehicle=, limits=, weights=).

    `VehicleParams.mu` is the road's friction, not the car's: a vehicle file that sets it fixes the
    controller's belief on every road, so it is written only with `with_mu=True`.
    """
    lines: list[str] = []
    for key, obj in params.items():
        if key not in PARAM_CLASSES or not isinstance(obj, PARAM_CLASSES[key]):
            raise ValueError(f"save_toml: {key}= must be a {PARAM_CLASSES.get(key, _Params).__name__}")
        lines.append(f"[{key}]")
        lines += [f"{name} = {value!r}" for name, value in obj.to_dict().items()
                  if with_mu or not (key == "vehicle" and name == "mu")]
        lines.append("")
    Path(path).write_text("\n".join(lines))
