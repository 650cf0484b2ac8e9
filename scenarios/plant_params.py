"""Typed, frozen, validated parameters of the closed-loop plant (the "real car"), not of the prediction model.

The plant is its own authority: it reads nothing from `model/`. Defaults are the BMW 320i of the CommonRoad
vehicle models [CR], vehicle 2 (`parameters_vehicle2`, DOT/ADAMS data), with the ADAMS-handbook
Magic-Formula tyre of [CR]; values marked *assumed* are not in [CR] and are documented in docs/plant.md.

* `ChassisParams`  -- mass, geometry, wheels, brake/drive split, load transfer, resistances;
* `TyreParams`     -- Magic-Formula coefficients (Pacejka [P], MF-2002 naming), relaxation lengths;
* `ActuatorParams` -- one second-order actuator (steering or longitudinal acceleration);
* `AbsParams`      -- the ABS / traction-control slip limiter;
* `PlantParams`    -- all of the above plus integration step and the loss-of-control criterion.

Every instance validates itself and raises `ValueError` naming the field and the value.

[CR] M. Althoff, M. Koschi, S. Manzinger, "CommonRoad: Composable benchmarks for motion planning on roads",
     IEEE IV 2017; M. Althoff, G. Wuersching, "CommonRoad: Vehicle Models", 2020 (tables 6, 7);
     PyPI `commonroad-vehicle-models` 3.0.2, `parameters_vehicle2.yaml`, `parameters_tire.yaml`.
[P]  H. B. Pacejka, "Tire and Vehicle Dynamics", 3rd ed., 2012, sec. 4.3.2 (MF combined slip) and ch. 7
     (transient slip, relaxation length).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields

GRAVITY_MPS2 = 9.81


class _Checked:
    """Validation shared by the numeric parameter classes: every field a finite number (bool allowed)."""

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, _Checked):
                continue
            if isinstance(value, bool):
                continue
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError(f"{type(self).__name__}.{f.name} must be a finite number, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        self._validate()

    def _validate(self) -> None:
        pass

    def _require(self, condition: bool, name: str, rule: str) -> None:
        if not condition:
            raise ValueError(f"{type(self).__name__}.{name} = {getattr(self, name)!r}: must be {rule}")

    def _positive(self, *names: str) -> None:
        for name in names:
            self._require(getattr(self, name) > 0, name, "> 0")

    def replace(self, **changes):
        """A validated copy with some fields changed (unknown names are an error)."""
        known = {f.name for f in fields(self)}  # type: ignore[arg-type]
        unknown = set(changes) - known
        if unknown:
            raise ValueError(f"{type(self).__name__} has no field(s) {sorted(unknown)}")
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


@dataclass(frozen=True)
class ChassisParams(_Checked):
    """Body, wheels and drivetrain. Defaults: [CR] vehicle 2 unless marked *assumed*."""

    mass_kg: float = 1093.3  # [CR] m
    yaw_inertia_kgm2: float = 1791.6  # [CR] I_z
    lf_m: float = 1.156  # [CR] a: CoG to front axle
    lr_m: float = 1.423  # [CR] b: CoG to rear axle
    cog_height_m: float = 0.575  # [CR] h_cg
    track_front_m: float = 1.387  # [CR] T_f (4.55 ft)
    track_rear_m: float = 1.364  # [CR] T_r (4.475 ft)
    length_m: float = 4.508  # [CR] l
    width_m: float = 1.610  # [CR] w
    # Body-centre position ahead of the CoG (footprint). [CR] gives no overhangs; 0 matches the prediction
    # model's collision circles, which are centred on the CoG.
    body_centre_ahead_of_cog_m: float = 0.0
    wheel_radius_m: float = 0.344  # [CR] R_w
    wheel_inertia_kgm2: float = 1.7  # [CR] I_y_w (per wheel)
    brake_split_front: float = 0.66  # [CR] T_sb
    drive_split_front: float = 0.0  # [CR] T_se = 0: rear-wheel drive, open differential
    # Share of the lateral load transfer taken by the front axle = front share of the roll stiffness. From
    # [CR]'s suspension spring rates (K_sf = 24453 N/m, K_sr = 19636 N/m): K_s T^2 / 2 per axle gives
    # 23.5 / 18.3 kNm/rad, front share 0.56 (roll centres at ground, [CR] h_raf = h_rar = 0).
    roll_stiffness_front_share: float = 0.56
    # Load transfer follows the body accelerations through a first-order lag (sprung-mass roll/pitch;
    # [CR]'s roll mode, sqrt(K_roll / I_roll) ~ 2 Hz, is approximated by tau = 1 / (2 pi 2 Hz) ~ 0.08 s).
    load_transfer_lag_s: float = 0.08
    ackermann_fraction: float = 1.0  # 1: full Ackermann front steer, 0: parallel (*assumed* 1)
    drag_coeff_kgpm: float = 0.39  # F = c v^2, c = rho cd A / 2 (cd 0.29, A 2.2 m^2; E90 3 series)
    rolling_resistance: float = 0.013  # f_r, passenger tyre on asphalt (*assumed*, typical 0.010-0.015)
    max_drive_power_w: float = 125_000.0  # 320i engine power (*assumed*, E90 320i 125 kW)
    # Floor of the driven wheels' surface speed in the power limit T_total <= P R_w / (R_w omega): keeps the
    # torque finite at standstill (P R_w / 1 m/s = 43 kNm, far above the 4 m/s^2 command range's 1.5 kNm).
    drive_power_min_wheel_speed_mps: float = 1.0
    # Smoothing of sign(omega) in brake and rolling-resistance torques [rad/s]; bounded by RK4 stability:
    # stiffness T_brake / (omega_eps I_w) ~ 800 1/s at full braking, |lambda dt| = 0.8 < 2.8.
    wheel_speed_eps_radps: float = 1.0

    @property
    def wheelbase_m(self) -> float:
        return self.lf_m + self.lr_m

    @property
    def static_axle_loads_n(self) -> tuple[float, float]:
        """Static (front, rear) axle loads [N]."""
        w = self.mass_kg * GRAVITY_MPS2
        return w * self.lr_m / self.wheelbase_m, w * self.lf_m / self.wheelbase_m

    def _validate(self) -> None:
        self._positive("mass_kg", "yaw_inertia_kgm2", "lf_m", "lr_m", "track_front_m", "track_rear_m",
                       "length_m", "width_m", "wheel_radius_m", "wheel_inertia_kgm2", "load_transfer_lag_s",
                       "max_drive_power_w", "drive_power_min_wheel_speed_mps", "wheel_speed_eps_radps")
        for name in ("cog_height_m", "drag_coeff_kgpm", "rolling_resistance"):
            self._require(getattr(self, name) >= 0, name, ">= 0")
        for name in ("brake_split_front", "drive_split_front", "roll_stiffness_front_share",
                     "ackermann_fraction"):
            self._require(0 <= getattr(self, name) <= 1, name, "in [0, 1]")
        self._require(self.rolling_resistance < 0.1, "rolling_resistance", "< 0.1")


@dataclass(frozen=True)
class TyreParams(_Checked):
    """Magic-Formula tyre, MF-2002 naming [P], coefficients of [CR] (ADAMS handbook) unless *assumed*.

    Sign conventions (those of the coefficient set): slip ratio kappa = (R omega - V_cx) / |V_cx| (> 0
    driving), slip angle alpha = atan(V_cy / |V_cx|) of the contact-point velocity in the wheel frame;
    p_ky1 < 0, so F_y opposes V_cy.
    """

    # longitudinal, pure slip
    p_cx1: float = 1.6411
    p_dx1: float = 1.1739
    p_dx2: float = -0.05  # *assumed*: peak-friction load degression (not in [CR]; typical -0.03 .. -0.15)
    p_dx3: float = 0.0  # camber term, unused (no camber)
    p_ex1: float = 0.46403
    p_kx1: float = 22.303
    p_hx1: float = 0.0012297
    p_vx1: float = -8.8098e-06
    # longitudinal, combined slip
    r_bx1: float = 13.276
    r_bx2: float = -13.778
    r_cx1: float = 1.2568
    r_ex1: float = 0.65225
    r_hx1: float = 0.0050722
    # lateral, pure slip
    p_cy1: float = 1.3507
    p_dy1: float = 1.0489
    p_dy2: float = -0.05  # *assumed*: peak-friction load degression (not in [CR]; typical -0.03 .. -0.2)
    p_dy3: float = -2.8821  # camber term, unused (no camber)
    p_ey1: float = -0.0074722
    p_ky1: float = -21.92  # K_y / F_z at the nominal load
    # *assumed*: cornering-stiffness load degression K_y ~ sin(2 atan(F_z / (p_ky2 F_z0))) [P eq. 4.E25],
    # normalised so that K_y(F_z0) = |p_ky1| F_z0 ([CR]'s value). 0 = proportional to load (as in [CR]).
    p_ky2: float = 2.0
    p_hy1: float = 0.0026747
    p_hy3: float = 0.031415
    p_vy1: float = 0.037318
    p_vy3: float = -0.32931
    # lateral, combined slip
    r_by1: float = 7.1433
    r_by2: float = 9.1916
    r_by3: float = -0.027856
    r_cy1: float = 1.0719
    r_ey1: float = -0.27572
    r_hy1: float = 5.7448e-06
    r_vy1: float = -0.027825
    r_vy3: float = -0.27568
    r_vy4: float = 12.12
    r_vy5: float = 1.9
    r_vy6: float = -10.704
    # Nominal wheel load F_z0 [N]: the static mean wheel load of the car, m g / 4 (*assumed*; [CR] gives
    # no FNOMIN). The road friction coefficient mu is the peak friction at this load (see docs/plant.md).
    nominal_load_n: float = 1093.3 * GRAVITY_MPS2 / 4
    # Shift / offset terms (conicity, ply steer: p_hx1, p_vx1, p_hy1, p_vy1, r_hx1, r_hy1, r_by3, r_vy*) make
    # a single tyre asymmetric; on a car they largely cancel between the mirrored left and right tyres and
    # the alignment. Off by default, so the car drives straight with zero steer.
    use_offsets: bool = False
    # Relaxation lengths of the transient slip [P ch. 7] (*assumed*, typical passenger car: sigma_kappa
    # 0.1-0.2 m, sigma_alpha 0.3-0.6 m).
    relaxation_long_m: float = 0.15
    relaxation_lat_m: float = 0.35
    # Low-speed damping of the transient slip [P sec. 7.2.3]: time constants [s] of the damping term,
    # faded out above low_speed_damping_mps.
    damping_long_s: float = 0.005
    damping_lat_s: float = 0.03
    low_speed_damping_mps: float = 3.0

    def _validate(self) -> None:
        self._positive("p_cx1", "p_dx1", "p_kx1", "p_cy1", "p_dy1", "r_cx1", "r_cy1", "nominal_load_n",
                       "relaxation_long_m", "relaxation_lat_m", "low_speed_damping_mps")
        self._require(self.p_ky1 < 0, "p_ky1", "< 0 (ISO/ADAMS sign convention)")
        self._require(self.p_ky2 >= 0, "p_ky2", ">= 0 (0: cornering stiffness proportional to load)")
        for name in ("p_ex1", "p_ey1", "r_ex1", "r_ey1"):
            self._require(getattr(self, name) <= 1, name, "<= 1 (Magic-Formula curvature)")
        for name in ("p_dx2", "p_dy2"):
            self._require(-0.5 < getattr(self, name) <= 0.5, name, "in (-0.5, 0.5]")
        for name in ("damping_long_s", "damping_lat_s"):
            self._require(getattr(self, name) >= 0, name, ">= 0")


@dataclass(frozen=True)
class ActuatorParams(_Checked):
    """A second-order actuator y'' = wn^2 (u(t - T_d) - y) - 2 zeta wn y', |y'| <= rate, y in [min, max]."""

    natural_freq_radps: float
    damping_ratio: float
    rate_limit_per_s: float  # [unit/s]
    min_value: float
    max_value: float
    dead_time_s: float = 0.0

    def _validate(self) -> None:
        self._positive("natural_freq_radps", "damping_ratio", "rate_limit_per_s")
        self._require(self.min_value < self.max_value, "min_value", f"< max_value = {self.max_value}")
        self._require(0 <= self.dead_time_s <= 0.5, "dead_time_s", "in [0, 0.5] s")


def _steering_default() -> ActuatorParams:
    # EPS / steering robot, road-wheel angle: 15 rad/s (2.4 Hz) bandwidth, zeta 0.8 (1.5 % overshoot),
    # 1.1 rad/s road-wheel rate (~1000 deg/s at the hand wheel over a 16:1 ratio), |delta| <= 0.55 rad,
    # 10 ms dead time (bus + controller cycle). *assumed*, within published EPS / steering-robot ranges.
    return ActuatorParams(natural_freq_radps=15.0, damping_ratio=0.8, rate_limit_per_s=1.1,
                          min_value=-0.55, max_value=0.55, dead_time_s=0.010)


def _accel_default() -> ActuatorParams:
    # Brake / drive: 12 rad/s, zeta 0.9, jerk <= 60 m/s^3 (full braking built up in ~0.2 s, ESP class),
    # command range [-11, 4] m/s^2, 20 ms dead time (brake hydraulics). *assumed*.
    return ActuatorParams(natural_freq_radps=12.0, damping_ratio=0.9, rate_limit_per_s=60.0,
                          min_value=-11.0, max_value=4.0, dead_time_s=0.020)


@dataclass(frozen=True)
class AbsParams(_Checked):
    """Ideal slip limiter on each wheel: brake (ABS) and drive (traction control) torque are scaled down
    linearly from 1 at |kappa| = start_fraction kappa* to 0 at end_fraction kappa*, kappa* the tyre's
    peak-force slip at the current mu and load. Traction control acts at all speeds; the brake limiter is
    off below min_speed_mps (0: down to standstill; a real ABS hands over to locked wheels at ~2 m/s, but in
    the double-track plant a wheel locked at low speed winds up its transient slip, see docs/plant.md).
    `enabled = False` turns both off."""

    enabled: bool = True
    start_fraction: float = 0.85
    end_fraction: float = 1.25
    min_speed_mps: float = 0.0

    def _validate(self) -> None:
        self._require(0 < self.start_fraction < self.end_fraction, "start_fraction",
                      f"in (0, end_fraction = {self.end_fraction})")
        self._require(self.min_speed_mps >= 0, "min_speed_mps", ">= 0")


#: largest plant step per brake sign-smoothing speed [s^2/rad] (`PlantParams._validate`): |lambda dt| <= 1.6
MAX_DT_PER_WHEEL_EPS = 0.002


@dataclass(frozen=True)
class PlantParams(_Checked):
    """Everything the double-track plant needs."""

    chassis: ChassisParams = field(default_factory=ChassisParams)
    tyre: TyreParams = field(default_factory=TyreParams)
    steering: ActuatorParams = field(default_factory=_steering_default)
    accel: ActuatorParams = field(default_factory=_accel_default)
    abs: AbsParams = field(default_factory=AbsParams)
    dt_s: float = 0.001  # fixed RK4 step: 1 kHz
    # Loss of control (a spin): |sideslip| above this while the speed is above spin_min_speed_mps. 30 deg
    # is far outside any recoverable road-car state (ESC intervenes at ~5-10 deg); below 5 m/s sideslip is
    # ill-defined (parking-speed manoeuvres reach large beta legitimately).
    spin_sideslip_rad: float = math.radians(30.0)
    spin_min_speed_mps: float = 5.0

    def _validate(self) -> None:
        self._require(0 < self.dt_s <= 0.005, "dt_s", "in (0, 0.005] s (the tyre modes need <= 5 ms)")
        # the braked wheel's sign smoothing is the stiffest mode, about 0.8 / wheel_speed_eps [1/ms] at full
        # braking: above this ratio RK4 turns it into a limit cycle and a car braked at rest creeps (3 ms at
        # eps 1 rad/s: 0.4 mm in 10 s; 5 ms: 0.6 m, 0.06 m/s)
        ratio = self.dt_s / self.chassis.wheel_speed_eps_radps
        if ratio > MAX_DT_PER_WHEEL_EPS:
            raise ValueError(f"PlantParams: dt_s / chassis.wheel_speed_eps_radps = {self.dt_s:g} / "
                             f"{self.chassis.wheel_speed_eps_radps:g} must be <= {MAX_DT_PER_WHEEL_EPS:g} "
                             "s^2/rad (the braked wheels' sign smoothing is unstable beyond: a car braked at "
                             "rest creeps)")
        self._positive("spin_sideslip_rad", "spin_min_speed_mps")
