"""What every controller here shares: the task (car, limits, weights, path, reference speed), the packing
of the model's parameter vector with the most critical obstacles, and the braking sequence of a fallback."""

from __future__ import annotations

import warnings

import numpy as np

from mmppi.modes import braking_limit_mps2, keep_most_critical, longitudinal_mode
from mmppi.settings import ControllerSettings
from model.layout import ParamLayout
from model.params import CostWeights, Limits, VehicleParams
from model.path import ReferencePath
from model.vehicle import NU, NX, Input, State


class ControllerTask:
    """Base of the controllers: task parameters and their packing into `p` (see `model.layout`)."""

    def __init__(self, settings: ControllerSettings | None, vehicle: VehicleParams | None,
                 limits: Limits | None, weights: CostWeights | None, path: ReferencePath | None,
                 v_ref_mps: float) -> None:
        self.settings = s = settings or ControllerSettings()
        self.vehicle, self.limits = vehicle or VehicleParams(), limits or Limits()
        self.weights = weights or CostWeights()
        self.path, self.v_ref_mps = path or ReferencePath.straight(), float(v_ref_mps)
        self.layout = ParamLayout(n_obstacles=s.n_obstacles, n_path_segments=s.n_path_segments)
        self.rate_limits = np.zeros(NU)
        self.rate_limits[Input.DELTA_RATE] = self.limits.max_steer_rate_radps
        self.rate_limits[Input.JERK] = self.limits.max_jerk_mps3
        self._warned_slots = False

    def _params(self, x: np.ndarray, obstacles: np.ndarray, path: ReferencePath | None,
                v_ref_mps: float | None) -> tuple[np.ndarray, np.ndarray]:
        """Nominal `p` and the obstacle rows it holds (at most the slot count, most critical kept)."""
        if path is not None:
            self.path = path
        if v_ref_mps is not None:
            self.v_ref_mps = float(v_ref_mps)
        obs, dropped = keep_most_critical(x, obstacles, self.layout.n_obstacles)
        if dropped and not self._warned_slots:
            warnings.warn(f"{dropped + len(obs)} obstacles perceived but the model has {len(obs)} slots; "
                          "keeping the most critical by TCPA", stacklevel=3)
            self._warned_slots = True
        p = self.layout.pack(vehicle=self.vehicle, limits=self.limits, weights=self.weights, path=self.path,
                             obstacles=obs, v_ref_mps=self.v_ref_mps, dt_s=self.settings.dt_s)
        return p, obs

    def _braking_sequence(self, x: np.ndarray) -> np.ndarray:
        """Maximum braking with the steering held (T, nu), from the state's acceleration if finite."""
        xs = np.zeros(NX)
        xs[State.AX] = x[State.AX] if np.isfinite(x[State.AX]) else 0.0
        return longitudinal_mode(xs, braking_limit_mps2(self.vehicle, self.limits), self.settings.horizon,
                                 self.settings.dt_s, self.limits)
