"""The closed-loop plant: a double-track (four-wheel) vehicle with Magic-Formula tyres and actuator dynamics.

Deliberately richer than, and independent of, the prediction model (`model/`): four wheels with spin
dynamics, transient (relaxation-length) slip, combined-slip Magic Formula, longitudinal and lateral load
transfer (lagged), Ackermann steer, brake/drive torque split with ABS / traction control, drag and rolling
resistance, and second-order steering and brake/drive actuators with dead time. Equations, parameters and
validation numbers: docs/plant.md.

Interface (shared with `scenarios.commonroad_plant.CommonRoadPlant`, see `Plant`):

    plant = DoubleTrackPlant(PlantParams(), mu=1.0)
    plant.reset(x_m=0, y_m=0, psi_rad=0, speed_mps=27.8)   # straight driving, actuators settled
    plant.step(steer_cmd_rad, accel_cmd_mps2)               # one fixed step dt_s (1 ms)
    plant.advance(steer_cmd_rad, accel_cmd_mps2, 0.05)      # n steps, commands held
    s = plant.state                                         # PlantState
    plant.loss_of_control                                   # None or time [s] of the first spin
    plant.footprint()                                       # (4, 2) body corners in the world frame

Commands are road-wheel steer angle [rad] (> 0 left) and longitudinal acceleration [m/s^2] (< 0 brake);
they pass through the actuators, so the vehicle sees their delayed, rate-limited, second-order response.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Protocol

import numpy as np

from scenarios.actuators import SecondOrderActuator
from scenarios.plant_params import ChassisParams, PlantParams
from scenarios.tyre_mf import MagicFormula

#: Wheel order of every per-wheel array: front left, front right, rear left, rear right.
WHEELS = ("FL", "FR", "RL", "RR")


class PlantIndex(IntEnum):
    """Index of the double-track plant's integrated state vector (units: m, rad, m/s, rad/s, -, m/s^2)."""

    X = 0
    Y = 1
    PSI = 2
    VX = 3
    VY = 4
    R = 5
    OMEGA = 6  # 6..9 wheel spin [rad/s], WHEELS order
    KAPPA = 10  # 10..13 transient slip ratio [-]
    TAN_ALPHA = 14  # 14..17 transient tan(slip angle) [-]
    AX_LT = 18  # lagged body accelerations driving the load transfer [m/s^2]
    AY_LT = 19


NS = 20


@dataclass(frozen=True)
class PlantState:
    """What the plant exposes at one instant. Body frame at the CoG; per-wheel arrays (4,) in WHEELS order."""

    t_s: float
    x_m: float
    y_m: float
    psi_rad: float
    vx_mps: float
    vy_mps: float
    r_radps: float
    steer_rad: float  # actual road-wheel angle (actuator output, bicycle-equivalent mean)
    accel_actuator_mps2: float  # actual output of the brake/drive actuator (the delivered demand)
    ax_mps2: float  # body-frame longitudinal acceleration of the CoG (vx' - r vy)
    ay_mps2: float  # body-frame lateral acceleration of the CoG (vy' + r vx)
    sideslip_rad: float  # atan2(vy, vx)
    speed_mps: float
    mu: float
    wheel_speed_radps: np.ndarray
    wheel_steer_rad: np.ndarray
    normal_load_n: np.ndarray
    friction_usage: np.ndarray  # sqrt(Fx^2 + Fy^2) / (mu Fz); MF combined slip may exceed 1 by ~10 %


class Plant(Protocol):
    """What the closed loop needs from a plant (DoubleTrackPlant, CommonRoadPlant)."""

    dt_s: float
    mu: float

    def reset(self, x_m: float = 0.0, y_m: float = 0.0, psi_rad: float = 0.0, speed_mps: float = 0.0,
              steer_rad: float = 0.0, accel_mps2: float = 0.0) -> None: ...

    def step(self, steer_cmd_rad: float, accel_cmd_mps2: float) -> None: ...

    def advance(self, steer_cmd_rad: float, accel_cmd_mps2: float, duration_s: float) -> None: ...

    @property
    def state(self) -> PlantState: ...

    @property
    def loss_of_control(self) -> float | None: ...

    def footprint(self) -> np.ndarray: ...


def footprint(x_m: float, y_m: float, psi_rad: float, chassis: ChassisParams | None = None) -> np.ndarray:
    """(4, 2) body corners [m] in the world frame: front-left, front-right, rear-right, rear-left.
    `chassis` gives length, width and the body-centre offset (default: `ChassisParams()`)."""
    chassis = chassis or _DEFAULT_CHASSIS
    c, s = math.cos(psi_rad), math.sin(psi_rad)
    cx = x_m + chassis.body_centre_ahead_of_cog_m * c
    cy = y_m + chassis.body_centre_ahead_of_cog_m * s
    hl, hw = chassis.length_m / 2, chassis.width_m / 2
    local = np.array([[hl, hw], [hl, -hw], [-hl, -hw], [-hl, hw]])
    rot = np.array([[c, -s], [s, c]])
    return local @ rot.T + np.array([cx, cy])


def rk4_step(f, x: list[float], h: float) -> list[float]:
    """One classical Runge-Kutta step of x' = f(x) on plain float lists (no numpy: ~20 states, 1 kHz)."""
    k1 = f(x)
    k2 = f([a + 0.5 * h * b for a, b in zip(x, k1, strict=True)])
    k3 = f([a + 0.5 * h * b for a, b in zip(x, k2, strict=True)])
    k4 = f([a + h * b for a, b in zip(x, k3, strict=True)])
    h6 = h / 6.0
    return [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True)]


_DEFAULT_CHASSIS = ChassisParams()


def whole_steps(duration_s: float, dt_s: float, where: str) -> int:
    """The number of plant steps in `duration_s`: a whole number (to 1e-6 of a step), >= 0, else ValueError
    (a rounded count would silently drop or add time: 0.4 ms at dt = 1 ms ran no step at all)."""
    n = duration_s / dt_s
    if duration_s < 0 or abs(n - round(n)) > 1e-6:
        raise ValueError(f"{where}: duration_s = {duration_s!r} must be >= 0 and a whole number of plant "
                         f"steps of {dt_s:g} s")
    return round(n)


def require_finite(where: str, **values: float) -> None:
    """Raise ValueError naming the first of `values` (argument name -> value) that is not a finite number.

    A NaN command would otherwise pass the actuators' clipping (comparisons with NaN are false) and poison
    the state silently; an infinite one would be clipped to an end stop and look like a valid command."""
    for name, value in values.items():
        try:
            finite = math.isfinite(value)
        except TypeError:
            finite = False
        if not finite:
            raise ValueError(f"{where}: {name} = {value!r}: must be a finite number")


def _clip01(v: float) -> float:
    return 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)


class DoubleTrackPlant:
    """Double-track vehicle, fixed-step RK4 at `params.dt_s` (1 kHz). See the module docstring and
    docs/plant.md. `mu` (road friction) may be changed between steps."""

    def __init__(self, params: PlantParams | None = None, mu: float = 1.0) -> None:
        self.params = params or PlantParams()
        self.dt_s = self.params.dt_s
        self.mu = mu
        ch = self.params.chassis
        self._tyre = MagicFormula.from_params(self.params.tyre)
        self._steer = SecondOrderActuator(self.params.steering, self.dt_s)
        self._accel = SecondOrderActuator(self.params.accel, self.dt_s)
        self._xw = (ch.lf_m, ch.lf_m, -ch.lr_m, -ch.lr_m)
        self._yw = (ch.track_front_m / 2, -ch.track_front_m / 2, ch.track_rear_m / 2, -ch.track_rear_m / 2)
        fzf, fzr = ch.static_axle_loads_n
        self._fz_static = (fzf / 2, fzf / 2, fzr / 2, fzr / 2)
        bf, df = ch.brake_split_front, ch.drive_split_front
        self._brake_share = (bf / 2, bf / 2, (1 - bf) / 2, (1 - bf) / 2)
        self._drive_share = (df / 2, df / 2, (1 - df) / 2, (1 - df) / 2)
        self.reset()

    @property
    def mu(self) -> float:
        return self._mu

    @mu.setter
    def mu(self, value: float) -> None:
        if not (0.05 <= value <= 2.0):
            raise ValueError(f"DoubleTrackPlant.mu = {value!r}: must be in [0.05, 2]")
        self._mu = float(value)

    # ------------------------------------------------------------------------------------------------------
    def reset(self, x_m: float = 0.0, y_m: float = 0.0, psi_rad: float = 0.0, speed_mps: float = 0.0,
              steer_rad: float = 0.0, accel_mps2: float = 0.0) -> None:
        """Straight-line driving at `speed_mps` (>= 0) along `psi_rad`, free-rolling wheels, no slip, no load
        transfer; actuators settled at `steer_rad`, `accel_mps2` (dead-time buffers full of them).
        Every argument must be finite (ValueError otherwise)."""
        require_finite("DoubleTrackPlant.reset", x_m=x_m, y_m=y_m, psi_rad=psi_rad, speed_mps=speed_mps,
                       steer_rad=steer_rad, accel_mps2=accel_mps2)
        if not speed_mps >= 0:
            raise ValueError(f"reset: speed_mps = {speed_mps!r}: must be >= 0")
        s = [0.0] * NS
        s[PlantIndex.X], s[PlantIndex.Y], s[PlantIndex.PSI] = float(x_m), float(y_m), float(psi_rad)
        s[PlantIndex.VX] = float(speed_mps)
        for i in range(4):
            s[PlantIndex.OMEGA + i] = speed_mps / self.params.chassis.wheel_radius_m
        self._s = s
        self.t_s = 0.0
        self._steer.reset(steer_rad)
        self._accel.reset(accel_mps2)
        self._loc: float | None = None
        self._cached: PlantState | None = None

    @property
    def loss_of_control(self) -> float | None:
        """Time [s] of the first loss-of-control event (|sideslip| > spin_sideslip_rad above
        spin_min_speed_mps), or None. The simulation keeps running after it."""
        return self._loc

    @property
    def state_vector(self) -> np.ndarray:
        """(NS,) copy of the integrated state, indexed by `PlantIndex`."""
        return np.array(self._s)

    # ------------------------------------------------------------------------------------------------------
    def _inputs(self) -> tuple:
        """Per-step (zero-order hold) quantities: wheel steer angles, drive and brake torques per wheel."""
        ch = self.params.chassis
        s = self._s
        d = self._steer.value
        t = math.tan(d)
        f = ch.ackermann_fraction * ch.track_front_m / (2 * ch.wheelbase_m)
        # Ackermann: cot(d_outer) - cot(d_inner) = T / L, about the bicycle angle d (left wheel inner if d>0).
        d_l = math.atan(t / (1 - f * t))
        d_r = math.atan(t / (1 + f * t))
        cs = (math.cos(d_l), math.cos(d_r), 1.0, 1.0)
        sn = (math.sin(d_l), math.sin(d_r), 0.0, 0.0)
        a = self._accel.value
        m_r = ch.mass_kg * ch.wheel_radius_m
        if a > 0:
            # The engine's power goes into the driven wheels, P = sum_i T_i omega_i = T_total omega_drive with
            # omega_drive the torque-share-weighted wheel speed: a spinning wheel absorbs power, so the limit
            # follows the wheels, not the car. The floor keeps the torque finite at standstill.
            omega_drive = sum(share * s[PlantIndex.OMEGA + i] for i, share in enumerate(self._drive_share))
            omega_min = ch.drive_power_min_wheel_speed_mps / ch.wheel_radius_m
            a = min(a, ch.max_drive_power_w / (m_r * max(omega_drive, omega_min)))
            drive = tuple(m_r * a * share for share in self._drive_share)
            brake = (0.0, 0.0, 0.0, 0.0)
        else:
            drive = (0.0, 0.0, 0.0, 0.0)
            brake = tuple(-m_r * a * share for share in self._brake_share)
        ab = self.params.abs
        # Traction control acts at every speed: nothing but the tyre opposes drive torque, so without it a
        # wheel spins up without bound, above all when pulling away on a slippery road. ABS acts down to
        # standstill by default too (min_speed_mps = 0): brake torque can at worst lock a wheel, but a wheel
        # locked at low speed winds the transient slip (the tyre's deflection state) far past the force
        # peak, because it relaxes only at |V| / sigma_k; releasing the brake then unwinds it through the
        # wheel and spins the wheel up to about twice the ground speed. Stopping stays well-behaved with the
        # limiter on: it acts on the transient slip, which at rest is the small deflection of a held tyre.
        speed = math.hypot(s[PlantIndex.VX], s[PlantIndex.VY])
        limit_drive = ab.enabled
        limit_brake = ab.enabled and speed > ab.min_speed_mps
        return cs, sn, (d_l, d_r, 0.0, 0.0), drive, brake, limit_drive, limit_brake

    def _deriv(self, s: list[float], inp: tuple, aux: bool = False):
        """Right-hand side ds/dt (list of NS floats); with aux also per-wheel (fz, fx, fy) and (ax, ay)."""
        cs, sn, _, drive, brake, limit_drive, limit_brake = inp
        ch, ty, ab = self.params.chassis, self.params.tyre, self.params.abs
        mu, mf = self._mu, self._tyre
        vx, vy, r = s[3], s[4], s[5]
        m, h, rw = ch.mass_kg, ch.cog_height_m, ch.wheel_radius_m
        d_long = m * h * s[18] / (2 * ch.wheelbase_m)
        chi = ch.roll_stiffness_front_share
        d_lat_f = m * h * s[19] * chi / ch.track_front_m
        d_lat_r = m * h * s[19] * (1 - chi) / ch.track_rear_m
        fz_st = self._fz_static
        fzs = (fz_st[0] - d_long - d_lat_f, fz_st[1] - d_long + d_lat_f,
               fz_st[2] + d_long - d_lat_r, fz_st[3] + d_long + d_lat_r)
        eps_w = ch.wheel_speed_eps_radps
        ds = [0.0] * NS
        sum_fx = sum_fy = mz = 0.0
        forces = []
        for i in range(4):
            xi, yi, c, sd = self._xw[i], self._yw[i], cs[i], sn[i]
            vxw, vyw = vx - r * yi, vy + r * xi
            vcx, vcy = vxw * c + vyw * sd, -vxw * sd + vyw * c
            om, kap, tal = s[6 + i], s[10 + i], s[14 + i]
            av = abs(vcx)
            dkap = (rw * om - vcx - av * kap) / ty.relaxation_long_m
            dtal = (vcy - av * tal) / ty.relaxation_lat_m
            w = 1.0 / (1.0 + (av / ty.low_speed_damping_mps) ** 2)
            kap_f = kap + w * ty.damping_long_s * dkap
            tal_f = tal + w * ty.damping_lat_s * dtal
            fz = fzs[i]
            fx, fy = mf.forces_scalar(kap_f, math.atan(tal_f), fz, mu)
            t_drive, t_brake = drive[i], brake[i]
            if (limit_drive and t_drive > 0 and kap_f > 0) or (limit_brake and t_brake > 0 and kap_f < 0):
                k_star = mf.peak_slip(fz, mu)
                span = (ab.end_fraction - ab.start_fraction) * k_star
                lim = _clip01((ab.end_fraction * k_star - abs(kap_f)) / span)
                t_drive, t_brake = t_drive * lim, t_brake * lim
            sgn = math.tanh(om / eps_w)
            t_roll = ch.rolling_resistance * max(fz, 0.0) * rw * sgn
            ds[6 + i] = (t_drive - t_brake * sgn - t_roll - rw * fx) / ch.wheel_inertia_kgm2
            ds[10 + i] = dkap
            ds[14 + i] = dtal
            fxb, fyb = fx * c - fy * sd, fx * sd + fy * c
            sum_fx += fxb
            sum_fy += fyb
            mz += xi * fyb - yi * fxb
            if aux:
                forces.append((fz, fx, fy))
        v = math.hypot(vx, vy)
        ax = (sum_fx - ch.drag_coeff_kgpm * v * vx) / m
        ay = (sum_fy - ch.drag_coeff_kgpm * v * vy) / m
        cp, sp = math.cos(s[2]), math.sin(s[2])
        ds[0] = vx * cp - vy * sp
        ds[1] = vx * sp + vy * cp
        ds[2] = r
        ds[3] = ax + r * vy
        ds[4] = ay - r * vx
        ds[5] = mz / ch.yaw_inertia_kgm2
        ds[18] = (ax - s[18]) / ch.load_transfer_lag_s
        ds[19] = (ay - s[19]) / ch.load_transfer_lag_s
        if aux:
            return ds, forces, (ax, ay)
        return ds

    # ------------------------------------------------------------------------------------------------------
    def step(self, steer_cmd_rad: float, accel_cmd_mps2: float) -> None:
        """Advance one fixed step dt_s: actuators first, then one RK4 step of the vehicle with the actuator
        outputs held over the step. Non-finite commands raise ValueError."""
        require_finite("DoubleTrackPlant.step", steer_cmd_rad=steer_cmd_rad, accel_cmd_mps2=accel_cmd_mps2)
        self._step(steer_cmd_rad, accel_cmd_mps2)

    def _step(self, steer_cmd_rad: float, accel_cmd_mps2: float) -> None:
        self._steer.step(steer_cmd_rad)
        self._accel.step(accel_cmd_mps2)
        inp = self._inputs()
        self._s = rk4_step(lambda s: self._deriv(s, inp), self._s, self.dt_s)
        self.t_s += self.dt_s
        self._cached = None
        if self._loc is None:
            vx, vy = self._s[3], self._s[4]
            p = self.params
            fast = vx * vx + vy * vy > p.spin_min_speed_mps**2
            if fast and abs(math.atan2(vy, vx)) > p.spin_sideslip_rad:
                self._loc = self.t_s

    def advance(self, steer_cmd_rad: float, accel_cmd_mps2: float, duration_s: float) -> None:
        """duration_s / dt_s steps with the commands held (zero-order hold). Non-finite arguments, a
        negative duration, or one that is not a whole number of steps raise ValueError."""
        require_finite("DoubleTrackPlant.advance", steer_cmd_rad=steer_cmd_rad, accel_cmd_mps2=accel_cmd_mps2,
                       duration_s=duration_s)
        for _ in range(whole_steps(duration_s, self.dt_s, "DoubleTrackPlant.advance")):
            self._step(steer_cmd_rad, accel_cmd_mps2)

    @property
    def state(self) -> PlantState:
        """The current `PlantState` (accelerations and tyre quantities evaluated at the current state)."""
        if self._cached is None:
            inp = self._inputs()
            s = self._s
            ds, forces, (ax, ay) = self._deriv(s, inp, aux=True)
            fz = np.array([max(f[0], 0.0) for f in forces])  # a lifted wheel carries 0, as its tyre sees
            usage = np.array([math.hypot(fx, fy) / (self._mu * max(z, 1.0)) for z, fx, fy in forces])
            vx, vy = s[3], s[4]
            self._cached = PlantState(
                t_s=self.t_s, x_m=s[0], y_m=s[1], psi_rad=s[2], vx_mps=vx, vy_mps=vy, r_radps=s[5],
                steer_rad=self._steer.value, accel_actuator_mps2=self._accel.value, ax_mps2=ax, ay_mps2=ay,
                sideslip_rad=math.atan2(vy, vx) if (vx or vy) else 0.0, speed_mps=math.hypot(vx, vy),
                mu=self._mu, wheel_speed_radps=np.array(s[6:10]), wheel_steer_rad=np.array(inp[2]),
                normal_load_n=fz, friction_usage=usage)
        return self._cached

    def footprint(self) -> np.ndarray:
        """(4, 2) body corners [m] in the world frame at the current state (see `footprint`)."""
        return footprint(self._s[0], self._s[1], self._s[2], self.params.chassis)
