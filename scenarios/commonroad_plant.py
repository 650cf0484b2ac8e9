"""Cross-check plant: the CommonRoad single-track drift model ("STD") behind the `Plant` interface.

Wraps `vehiclemodels.vehicle_dynamics_std.vehicle_dynamics_std` with `parameters_vehicle2` (BMW 320i) of the
PyPI package `commonroad-vehicle-models` (optional extra; M. Althoff, G. Wuersching, "CommonRoad: Vehicle
Models", 2020). Its states are [x, y, delta, v, psi, r, beta, omega_f, omega_r]; its inputs steering
velocity and longitudinal acceleration. The wrapper:

* puts the same actuators in front (`scenarios.actuators`, `PlantParams.steering` / `.accel`): the steering
  actuator gives the road-wheel angle delta_act(t), fed to the model as the steering velocity
  (delta_act - delta) / dt, so the model's delta equals delta_act at the end of each step; CommonRoad's own
  steering limits (0.4 rad/s) are widened to 10x the actuator's, so the actuator is the only limit;
* maps road friction mu the same way as the double-track plant: the tyre's peak friction coefficients
  p_dx1, p_dy1 are set to mu (slip stiffnesses unchanged);
* adds the double-track plant's ABS idea in its simplest form (the model has per-axle wheels but one
  acceleration input): the brake command is scaled down when the larger axle slip exceeds the tyre's peak
  slip (`AbsParams`, off below `ABS_MIN_SPEED_MPS`), else full braking locks the wheels; likewise traction
  control scales a drive command on the driven axle's slip, at all speeds, else full throttle on a slippery
  road spins the driven wheels up without bound;
* fades a braking command to 0 below 0.1 m/s (the model's kinematic low-speed blend would otherwise reverse
  the car);
* integrates with RK4 at dt_s (1 kHz) with sub-steps where the wheel-spin mode is stiff: its eigenvalue is
  about R_w^2 p_kx1 F_z / (I_w max(v, 0.1)) (plus the traction control's gain while it acts), so
  ceil(|lambda| dt / 2) sub-steps keep |lambda h| <= 2.

The CommonRoad model's tyre uses the combined-slip offsets as published (small lateral pull under braking);
per-wheel loads and friction usage are not part of it: `normal_load_n` is the axle load halved and
`friction_usage` the body-acceleration estimate sqrt(ax^2 + ay^2) / (mu g), the same for all wheels.
"""

from __future__ import annotations

import math

import numpy as np

from scenarios.actuators import SecondOrderActuator
from scenarios.plant import PlantState, footprint, require_finite, rk4_step, whole_steps
from scenarios.plant_params import GRAVITY_MPS2, ChassisParams, PlantParams

#: The requirement string of the optional extra.
REQUIREMENT = "commonroad-vehicle-models>=3.0.2"

#: The brake slip limiter (ABS) is off below max(AbsParams.min_speed_mps, this) [m/s]. The model's slip is
#: the wheel speed over a ground speed floored at 0.1 m/s, and below 0.2 m/s a kinematic model is blended in,
#: so near standstill the slip is ill-defined: limiting on it there keeps releasing the brake (measured with
#: the limiter down to standstill: 8.9 s instead of 3.8 s to stop from 100 km/h, creeping at the end).
ABS_MIN_SPEED_MPS = 2.0


class CommonRoadPlant:
    """CommonRoad STD model with the project's actuators; same interface as `DoubleTrackPlant`."""

    def __init__(self, params: PlantParams | None = None, mu: float = 1.0) -> None:
        from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
        from vehiclemodels.utils.tire_model import formula_longitudinal
        from vehiclemodels.vehicle_dynamics_std import vehicle_dynamics_std

        self.params = params or PlantParams()
        self.dt_s = self.params.dt_s
        self._f = vehicle_dynamics_std
        self._p = parameters_vehicle2()  # a fresh, mutable dataclass tree per plant
        st = self._p.steering
        steer = self.params.steering
        st.max, st.min = steer.max_value + 0.05, steer.min_value - 0.05
        st.v_max, st.v_min = 10 * steer.rate_limit_per_s, -10 * steer.rate_limit_per_s
        self._fx_long = formula_longitudinal
        self._steer = SecondOrderActuator(self.params.steering, self.dt_s)
        self._accel = SecondOrderActuator(self.params.accel, self.dt_s)
        self._chassis = ChassisParams(mass_kg=self._p.m, yaw_inertia_kgm2=self._p.I_z, lf_m=self._p.a,
                                      lr_m=self._p.b, length_m=self._p.l, width_m=self._p.w)
        self.mu = mu
        self.reset()

    @property
    def mu(self) -> float:
        return self._mu

    @mu.setter
    def mu(self, value: float) -> None:
        if not (0.05 <= value <= 2.0):
            raise ValueError(f"CommonRoadPlant.mu = {value!r}: must be in [0.05, 2]")
        self._mu = float(value)
        self._p.tire.p_dx1 = self._mu
        self._p.tire.p_dy1 = self._mu
        self._k_star = self._peak_slip()

    def _peak_slip(self) -> float:
        """Slip (CommonRoad sign: > 0 braking) of the longitudinal force peak, by a grid search."""
        grid = np.linspace(0.005, 0.6, 600)
        fz = self._p.m * GRAVITY_MPS2 / 2
        f = [abs(self._fx_long(s, 0.0, fz, self._p.tire)) for s in grid]
        return float(grid[int(np.argmax(f))])

    def reset(self, x_m: float = 0.0, y_m: float = 0.0, psi_rad: float = 0.0, speed_mps: float = 0.0,
              steer_rad: float = 0.0, accel_mps2: float = 0.0) -> None:
        """Straight driving at `speed_mps` along `psi_rad`, actuators settled (see DoubleTrackPlant.reset).
        Every argument must be finite (ValueError otherwise)."""
        require_finite("CommonRoadPlant.reset", x_m=x_m, y_m=y_m, psi_rad=psi_rad, speed_mps=speed_mps,
                       steer_rad=steer_rad, accel_mps2=accel_mps2)
        if not speed_mps >= 0:
            raise ValueError(f"reset: speed_mps = {speed_mps!r}: must be >= 0")
        self._steer.reset(steer_rad)
        self._accel.reset(accel_mps2)
        d = self._steer.value
        w = speed_mps / self._p.R_w
        self._x = [float(x_m), float(y_m), d, float(speed_mps), float(psi_rad), 0.0, 0.0, w * math.cos(d), w]
        self.t_s = 0.0
        self._loc: float | None = None
        self._last_u = (0.0, 0.0)

    @property
    def loss_of_control(self) -> float | None:
        """Time [s] of the first |beta| > spin_sideslip_rad above spin_min_speed_mps, or None."""
        return self._loc

    def _rhs(self, x: list[float], u: tuple[float, float]) -> list[float]:
        return self._f(list(x), list(u), self._p)

    def _slip_factor(self, x: list[float], braking: bool) -> float:
        """Scaling in [0, 1] of a brake (`braking`) or drive command by the slip limiter (`AbsParams`) at
        state `x`, from the larger slip of the axles the command acts on (the model has one acceleration
        input)."""
        p, ab = self._p, self.params.abs
        if not ab.enabled or (braking and x[3] <= max(ab.min_speed_mps, ABS_MIN_SPEED_MPS)):
            return 1.0
        v, beta, delta = x[3], x[6], x[2]
        u_wf = v * math.cos(beta) * math.cos(delta) + (v * math.sin(beta) + p.a * x[5]) * math.sin(delta)
        u_wf = max(u_wf, 0.1)
        u_wr = max(v * math.cos(beta), 0.1)
        slip_f, slip_r = 1 - p.R_w * x[7] / u_wf, 1 - p.R_w * x[8] / u_wr  # CommonRoad sign: > 0 braking
        if braking:
            slip = max(slip_f, slip_r)
        else:
            slip = max(-slip_f if p.T_se > 0 else 0.0, -slip_r if p.T_se < 1 else 0.0)  # driven axles only
        k = self._k_star
        return min(max((ab.end_fraction * k - slip) / ((ab.end_fraction - ab.start_fraction) * k), 0.0), 1.0)

    def step(self, steer_cmd_rad: float, accel_cmd_mps2: float) -> None:
        """One fixed step dt_s: actuators, then RK4 (with stiffness sub-steps) of the CommonRoad model.
        Non-finite commands raise ValueError."""
        require_finite("CommonRoadPlant.step", steer_cmd_rad=steer_cmd_rad, accel_cmd_mps2=accel_cmd_mps2)
        self._step(steer_cmd_rad, accel_cmd_mps2)

    def _step(self, steer_cmd_rad: float, accel_cmd_mps2: float) -> None:
        delta = self._steer.step(steer_cmd_rad)
        a = self._accel.step(accel_cmd_mps2)
        x, dt, p, ab = self._x, self.dt_s, self._p, self.params.abs
        steer_rate = (delta - x[2]) / dt
        # Wheel-spin stiffness |d omega' / d omega| = R_w^2 / (I_w v) times the tyre's slip stiffness and,
        # while traction control acts, its torque gain m a / ((end - start) kappa*).
        stiffness = p.tire.p_kx1 * p.m * GRAVITY_MPS2 * 0.7
        if a < 0:
            a *= self._slip_factor(x, braking=True) * min(max(x[3] / 0.1, 0.0), 1.0)
        elif a > 0 and ab.enabled:
            stiffness += p.m * a / ((ab.end_fraction - ab.start_fraction) * self._k_star)
        lam = p.R_w ** 2 * stiffness / (p.I_y_w * max(abs(x[3]), 0.1))
        n = max(1, math.ceil(lam * dt / 2.0))
        h = dt / n
        if a > 0 and ab.enabled:
            # Traction control inside the right-hand side: held over a step, it would switch the drive fully
            # on and off on alternate steps (the wheel mode is far faster than 1 ms at low speed).
            def rhs(s: list[float]) -> list[float]:
                return self._rhs(s, (steer_rate, a * self._slip_factor(s, braking=False)))
        else:
            def rhs(s: list[float]) -> list[float]:
                return self._rhs(s, (steer_rate, a))
        for _ in range(n):
            x = rk4_step(rhs, x, h)
            x[7], x[8] = max(x[7], 0.0), max(x[8], 0.0)  # the model forbids negative wheel spin
        if a > 0 and ab.enabled:
            a *= self._slip_factor(x, braking=False)
        self._last_u = (steer_rate, a)
        x[2] = delta
        self._x = x
        self.t_s += dt
        spin = x[3] > self.params.spin_min_speed_mps and abs(x[6]) > self.params.spin_sideslip_rad
        if self._loc is None and spin:
            self._loc = self.t_s

    def advance(self, steer_cmd_rad: float, accel_cmd_mps2: float, duration_s: float) -> None:
        """duration_s / dt_s steps with the commands held. Non-finite arguments, a negative duration or
        one that is not a whole number of steps raise ValueError."""
        require_finite("CommonRoadPlant.advance", steer_cmd_rad=steer_cmd_rad, accel_cmd_mps2=accel_cmd_mps2,
                       duration_s=duration_s)
        for _ in range(whole_steps(duration_s, self.dt_s, "CommonRoadPlant.advance")):
            self._step(steer_cmd_rad, accel_cmd_mps2)

    @property
    def state(self) -> PlantState:
        x, p = self._x, self._p
        f = self._rhs(x, self._last_u)
        v, beta, r = x[3], x[6], x[5]
        ax = f[3] * math.cos(beta) - v * math.sin(beta) * (f[6] + r)
        ay = f[3] * math.sin(beta) + v * math.cos(beta) * (f[6] + r)
        a_lt = self._accel.value
        lwb = p.a + p.b
        fzf = p.m * (GRAVITY_MPS2 * p.b - a_lt * p.h_s) / lwb / 2
        fzr = p.m * (GRAVITY_MPS2 * p.a + a_lt * p.h_s) / lwb / 2
        usage = math.hypot(ax, ay) / (self._mu * GRAVITY_MPS2)
        return PlantState(
            t_s=self.t_s, x_m=x[0], y_m=x[1], psi_rad=x[4], vx_mps=v * math.cos(beta),
            vy_mps=v * math.sin(beta), r_radps=r, steer_rad=x[2], accel_actuator_mps2=a_lt, ax_mps2=ax,
            ay_mps2=ay, sideslip_rad=beta,
            speed_mps=abs(v), mu=self._mu, wheel_speed_radps=np.array([x[7], x[7], x[8], x[8]]),
            wheel_steer_rad=np.array([x[2], x[2], 0.0, 0.0]), normal_load_n=np.array([fzf, fzf, fzr, fzr]),
            friction_usage=np.full(4, usage))

    def footprint(self) -> np.ndarray:
        """(4, 2) body corners [m] in the world frame (CommonRoad l x w, centred on the CoG)."""
        return footprint(self._x[0], self._x[1], self._x[4], self._chassis)
