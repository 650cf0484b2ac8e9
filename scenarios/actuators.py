"""Second-order actuators with dead time, rate and position limits (steering angle, longitudinal accel).

    y'' = wn^2 (u(t - T_d) - y) - 2 zeta wn y',      |y'| <= rate_limit,      min <= y <= max

The linear part is discretised exactly (zero-order hold on the command, matrix exponential computed once);
after each step the rate and then the position are clipped (at a position limit the rate pointing outwards
is zeroed), which is how a rate-limited servo with end stops behaves. The dead time is a FIFO of
round(T_d / dt) commands. The command itself is clipped to [min, max] first; a non-finite command or reset
value is a ValueError (clipping would pass NaN through and turn +-inf into a plausible end-stop command).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from scipy.linalg import expm

from scenarios.plant_params import ActuatorParams


class SecondOrderActuator:
    """One actuator stepped at a fixed dt. `value` is the output y, `rate` its derivative y'."""

    def __init__(self, params: ActuatorParams, dt_s: float) -> None:
        self.params = params
        self.dt_s = float(dt_s)
        wn, zeta = params.natural_freq_radps, params.damping_ratio
        a = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
        b = np.array([0.0, wn * wn])
        # Exact ZOH: [[Ad, Bd], [0, 1]] = expm([[A, B], [0, 0]] dt)
        aug = np.zeros((3, 3))
        aug[:2, :2] = a
        aug[:2, 2] = b
        e = expm(aug * self.dt_s)
        self._ad = tuple(map(float, e[:2, :2].ravel()))
        self._bd = (float(e[0, 2]), float(e[1, 2]))
        self.delay_steps = round(params.dead_time_s / self.dt_s)
        self.reset(0.0)

    def reset(self, value: float) -> None:
        """Settle at `value` (clipped to the limits): zero rate, dead-time buffer full of `value`."""
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"SecondOrderActuator.reset: value = {value!r}: must be a finite number")
        v = min(max(v, self.params.min_value), self.params.max_value)
        self.value = v
        self.rate = 0.0
        self._buffer: deque[float] = deque([v] * self.delay_steps)

    def step(self, command: float) -> float:
        """Advance one dt with `command` [unit]; returns the new output value."""
        p = self.params
        u = float(command)
        if not math.isfinite(u):
            raise ValueError(f"SecondOrderActuator.step: command = {command!r}: must be a finite number")
        u = min(max(u, p.min_value), p.max_value)
        if self.delay_steps:
            self._buffer.append(u)
            u = self._buffer.popleft()
        a00, a01, a10, a11 = self._ad
        y = a00 * self.value + a01 * self.rate + self._bd[0] * u
        yd = a10 * self.value + a11 * self.rate + self._bd[1] * u
        # Rate limit: the output cannot have moved faster than the limit during this step.
        max_dy = p.rate_limit_per_s * self.dt_s
        if y - self.value > max_dy:
            y = self.value + max_dy
        elif self.value - y > max_dy:
            y = self.value - max_dy
        yd = min(max(yd, -p.rate_limit_per_s), p.rate_limit_per_s)
        if y >= p.max_value:
            y, yd = p.max_value, min(yd, 0.0)
        elif y <= p.min_value:
            y, yd = p.min_value, max(yd, 0.0)
        self.value, self.rate = y, yd
        return y
