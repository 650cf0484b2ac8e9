"""From a plan to the actuator commands: the interface between a controller and the plant's actuators.

The prediction model's `delta` and `ax` are the steer angle and acceleration the car *has*; they change
by the planned steer rate and jerk with no lag. The plant's actuators (`scenarios.actuators`) answer a
command with dead time and a second-order lag, whose first moment (the mean delay of its step response)
is tau = T_d + 2 zeta / wn: 0.117 s for the steering and 0.170 s for the brakes/drive (docs/plant.md).
Two ways to bridge them:

* `integrate`: the commands are the controller's own integrators of the applied rates,
  held for the control period, and the state estimate's `delta`, `ax` are those commands. The plan is
  made as if the commands were delivered at once; the car brakes and steers ~tau later than predicted.
* `lead` (the default): the state estimate's `delta`, `ax` are the measured actuator outputs (a
  steer-angle sensor, the delivered brake/drive demand), so every plan starts from what the car has. The
  command at time t is the plan's own steer angle / acceleration at t + tau (the plan's inputs integrated
  from the measured value), so that the lagging actuator delivers roughly the plan on time. It needs the
  actuators' tau, which an engineer identifies once per car; it is not tuned per scenario and it applies
  to every controller alike.

Both clip the commands to the steer and acceleration limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.params import Limits
from model.vehicle import Input
from scenarios.plant_params import ActuatorParams, PlantParams

ACTUATIONS = ("integrate", "lead")
#: Plans reach the actuators one lag ahead, from the measured outputs (RESULTS.md has both).
DEFAULT_ACTUATION = "lead"


def equivalent_delay_s(act: ActuatorParams) -> float:
    """Mean delay [s] of the actuator's step response: dead time + 2 zeta / wn (the rate limit ignored)."""
    return act.dead_time_s + 2.0 * act.damping_ratio / act.natural_freq_radps


def integrated_input(u: np.ndarray, dt_s: float, t_s: float) -> float:
    """Integral from 0 to t_s of the zero-order-hold sequence u (one value per dt_s; the last one held)."""
    if t_s <= 0.0 or len(u) == 0:
        return 0.0
    full = min(int(t_s // dt_s), len(u))
    rest = t_s - full * dt_s
    return float(u[:full].sum() * dt_s + u[min(full, len(u) - 1)] * rest)


@dataclass
class _Lead:
    """The plan being delivered: its start time [s], measured start values and input sequence."""

    t0_s: float
    steer0_rad: float
    ax0_mps2: float
    u_plan: np.ndarray  # (T, nu)


class Actuation:
    """Turns plans into steer-angle and acceleration commands (module docstring); one per run."""

    def __init__(self, kind: str, plant_params: PlantParams, lim: Limits, dt_s: float) -> None:
        if kind not in ACTUATIONS:
            raise ValueError(f"actuation must be one of {', '.join(ACTUATIONS)}, got {kind!r}")
        self.kind, self.lim, self.dt_s = kind, lim, float(dt_s)
        self.lead_s = ((equivalent_delay_s(plant_params.steering), equivalent_delay_s(plant_params.accel))
                       if kind == "lead" else (0.0, 0.0))
        self.steer_rad = self.ax_mps2 = 0.0  # the commands
        self._u = np.zeros(2)
        self._lead: _Lead | None = None

    def estimate(self, measured_steer_rad: float, measured_ax_mps2: float) -> tuple[float, float]:
        """The state estimate's (delta, ax): the commands (`integrate`) or the measured outputs (`lead`)."""
        if self.kind == "lead":
            return measured_steer_rad, measured_ax_mps2
        return self.steer_rad, self.ax_mps2

    def apply(self, t_s: float, plan_u_applied: np.ndarray, plan_u: np.ndarray,
              measured_steer_rad: float, measured_ax_mps2: float) -> None:
        """A new plan, made from the state at t_s, takes effect now."""
        self._u = np.asarray(plan_u_applied, dtype=float)
        self._lead = _Lead(t_s, measured_steer_rad, measured_ax_mps2, np.asarray(plan_u, dtype=float))

    def command(self, t_s: float, step_s: float) -> tuple[float, float]:
        """The commands (steer [rad], accel [m/s^2]) for the plant step that ends at t_s + step_s."""
        lim = self.lim
        if self.kind == "lead" and self._lead is not None:
            ld = self._lead
            ahead = t_s + step_s - ld.t0_s
            steer = ld.steer0_rad + integrated_input(ld.u_plan[:, Input.DELTA_RATE], self.dt_s,
                                                     ahead + self.lead_s[0])
            ax = ld.ax0_mps2 + integrated_input(ld.u_plan[:, Input.JERK], self.dt_s, ahead + self.lead_s[1])
        else:
            steer = self.steer_rad + self._u[Input.DELTA_RATE] * step_s
            ax = self.ax_mps2 + self._u[Input.JERK] * step_s
        if not (math.isfinite(steer) and math.isfinite(ax)):
            raise FloatingPointError("non-finite actuator command")
        self.steer_rad = float(np.clip(steer, -lim.max_steer_rad, lim.max_steer_rad))
        self.ax_mps2 = float(np.clip(ax, lim.min_accel_mps2, lim.max_accel_mps2))
        return self.steer_rad, self.ax_mps2
