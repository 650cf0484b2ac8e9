"""The task a controller serves (car, limits, weights, reference path and speed) and what it does with it:
the packing of the model's parameter vector with the most critical perceived obstacles, and the braking
sequence of a fallback. Every controller here *holds* one `ControllerTask` (`ctl.task`)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from mmppi.modes import braking_limit_mps2, keep_most_critical, longitudinal_mode
from model.layout import ParamLayout
from model.params import CostWeights, Limits, VehicleParams
from model.path import ReferencePath
from model.vehicle import NU, NX, Input, State


def obstacle_rows(obstacles: Any) -> np.ndarray:
    """Perceived obstacles as float rows (n, 5) `(x, y, vx, vy, radius)`: one row of 5, or (n, 5), or
    empty. Another width is a ValueError: reshaping, say, five rows of four into rows of five would
    scramble them into obstacles nobody perceived."""
    obs = np.asarray(obstacles, dtype=float)
    if obs.size == 0:
        return obs.reshape(0, 5)
    if obs.ndim == 1 and obs.shape == (5,):
        return obs.reshape(1, 5)
    if obs.ndim != 2 or obs.shape[1] != 5:
        raise ValueError(f"obstacles must be rows (n, 5) of (x, y, vx, vy, radius), got shape {obs.shape}")
    return obs

class ControllerTask:
    """Task parameters and their packing into `p` (see `model.layout`). Packing never changes the task."""

    def __init__(self, vehicle: VehicleParams | None = None, limits: Limits | None = None,
                 weights: CostWeights | None = None, path: ReferencePath | None = None,
                 v_ref_mps: float = 20.0, n_obstacles: int = 2, n_path_segments: int = 4,
                 dt_s: float = 0.05) -> None:
        self.vehicle, self.limits = vehicle or VehicleParams(), limits or Limits()
        self.weights = weights or CostWeights()
        self.path, self.v_ref_mps = path or ReferencePath.straight(), float(v_ref_mps)
        if not np.isfinite(self.v_ref_mps):
            raise ValueError(f"v_ref_mps = {v_ref_mps!r}: must be finite")
        self.dt_s = dt_s
        if len(self.path.segments) > n_path_segments:  # found now, not in every step's fallback
            n = len(self.path.segments)
            raise ValueError(f"the reference path has {n} pieces but the controller has n_path_segments = "
                             f"{n_path_segments} slots (raise it, e.g. --setting n_path_segments={n})")
        self.layout = ParamLayout(n_obstacles=n_obstacles, n_path_segments=n_path_segments)
        self.rate_limits = np.zeros(NU)
        self.rate_limits[Input.DELTA_RATE] = self.limits.max_steer_rate_radps
        self.rate_limits[Input.JERK] = self.limits.max_jerk_mps3
        self._warned: set[str] = set()

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            warnings.warn(message, stacklevel=4)
            self._warned.add(key)

    def usable_obstacles(self, obstacles: np.ndarray) -> np.ndarray:
        """The rows `(x, y, vx, vy, radius)` that are finite with radius >= 0; the others are dropped with
        one warning (a bad perception row must not stop the control loop)."""
        obs = np.asarray(obstacles, dtype=float).reshape(-1, 5)
        good = np.all(np.isfinite(obs), axis=1) & (obs[:, 4] >= 0)
        if not good.all():
            self._warn_once("bad_rows", f"dropping {int((~good).sum())} perceived obstacle row(s) that are "
                                        "non-finite or have a negative radius, e.g. "
                                        f"{obs[~good][0].tolist()}")
        return obs[good]

    def params(self, x: np.ndarray, obstacles: np.ndarray, path: ReferencePath | None = None,
               v_ref_mps: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Nominal `p` and the obstacle rows it holds (usable rows; at most the slot count, most critical
        kept). `path` and `v_ref_mps` override the task's for this call only."""
        obs, dropped = keep_most_critical(x, self.usable_obstacles(obstacles), self.layout.n_obstacles,
                                          self.vehicle, self.limits)
        if dropped:
            n = dropped + len(obs)
            self._warn_once("slots", f"{n} obstacle rows (circles) perceived but the model has {len(obs)} "
                                     "slots; keeping the most critical by TCPA (raise it, e.g. --setting "
                                     f"n_obstacles={n})")
        p = self.layout.pack(vehicle=self.vehicle, limits=self.limits, weights=self.weights,
                             path=path or self.path, obstacles=obs,
                             v_ref_mps=self.v_ref_mps if v_ref_mps is None else float(v_ref_mps),
                             dt_s=self.dt_s)
        return p, obs

    def braking_sequence(self, x: np.ndarray, horizon: int) -> np.ndarray:
        """Maximum braking with the steering held (T, nu), from the state's acceleration if finite."""
        xs = np.zeros(NX)
        xs[State.AX] = x[State.AX] if np.isfinite(x[State.AX]) else 0.0
        return longitudinal_mode(xs, braking_limit_mps2(self.vehicle, self.limits), horizon, self.dt_s,
                                 self.limits)
