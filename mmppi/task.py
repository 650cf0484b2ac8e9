"""The task a controller serves (car, limits, weights, reference path and speed) and what it does with it:
the packing of the model's parameter vector with the most critical perceived obstacles, and the braking
sequence of a fallback. Every controller here *holds* one `ControllerTask` (`ctl.task`)."""

from __future__ import annotations

import sys
import warnings
from typing import Any

import numpy as np

from mmppi.modes import braking_limit_mps2, longitudinal_mode, most_critical_rows
from model.layout import ParamLayout
from model.params import CostWeights, Limits, VehicleParams
from model.path import ReferencePath
from model.vehicle import NU, NX, Input, State


def obstacle_rows(obstacles: Any) -> np.ndarray:
    """Perceived obstacles as float rows (n, 5) `(x, y, vx, vy, radius)`: one row of 5, or (n, 5), or
    empty (None too). Another width is a ValueError: reshaping, say, five rows of four into rows of five
    would scramble them into obstacles nobody perceived."""
    if obstacles is None:
        return np.zeros((0, 5))
    obs = np.asarray(obstacles, dtype=float)
    if obs.size == 0:
        return obs.reshape(0, 5)
    if obs.ndim == 1 and obs.shape == (5,):
        return obs.reshape(1, 5)
    if obs.ndim != 2 or obs.shape[1] != 5:
        raise ValueError(f"obstacles must be rows (n, 5) of (x, y, vx, vy, radius), got shape {obs.shape}")
    return obs


def state_vector(x: Any) -> np.ndarray:
    """The state as float (nx,) `[X, Y, psi, vx, vy, r, theta, delta, ax]`; a (1, nx) or (nx, 1) array is
    accepted, any other shape is a ValueError (a (3, 3) array is not a state)."""
    arr = np.asarray(x, dtype=float)
    if arr.size != NX or sum(n > 1 for n in arr.shape) > 1:
        raise ValueError(f"state must have shape ({NX},) = [X, Y, psi, vx, vy, r, theta, delta, ax], "
                         f"got {arr.shape}")
    return arr.reshape(NX)


def input_sequence(u: Any, horizon: int) -> np.ndarray:
    """An input sequence as float (T, nu) `[delta_rate, jerk]` per step; another shape is a ValueError (a
    (nu, T) array reshaped would interleave the two inputs)."""
    arr = np.asarray(u, dtype=float)
    if arr.shape != (horizon, NU):
        raise ValueError(f"input sequence must have shape (T, nu) = ({horizon}, {NU}) of "
                         f"[delta_rate, jerk] rows, got {arr.shape}")
    return arr.copy()


def warn_caller(message: str) -> None:
    """A UserWarning attributed to the first caller outside this package (the line of the user's loop
    that called `step`, not a line of ours, however deep the call); by module name, not file path."""
    level, frame = 1, sys._getframe(0)
    while frame is not None and frame.f_globals.get("__name__", "").partition(".")[0] == "mmppi":
        frame, level = frame.f_back, level + 1
    warnings.warn(message, stacklevel=level)


class ControllerTask:
    """Task parameters and their packing into `p` (see `model.layout`). Packing never changes the task."""

    def __init__(self, vehicle: VehicleParams | None = None, limits: Limits | None = None,
                 weights: CostWeights | None = None, path: ReferencePath | None = None,
                 v_ref_mps: float = 20.0, n_obstacles: int = 2, n_path_segments: int = 4,
                 dt_s: float = 0.05) -> None:
        self.vehicle, self.limits = vehicle or VehicleParams(), limits or Limits()
        self.weights = weights or CostWeights()
        self.path, self.v_ref_mps = path or ReferencePath.straight(), float(v_ref_mps)
        self.dt_s = dt_s
        self.layout = ParamLayout(n_obstacles=n_obstacles, n_path_segments=n_path_segments)
        self.check_task(self.path, v_ref_mps)  # found now, not in every step's fallback
        self.rate_limits = np.zeros(NU)
        self.rate_limits[Input.DELTA_RATE] = self.limits.max_steer_rate_radps
        self.rate_limits[Input.JERK] = self.limits.max_jerk_mps3
        self._warned: set[str] = set()

    def check_task(self, path: ReferencePath | None = None, v_ref_mps: float | None = None) -> None:
        """ValueError unless `path` fits the path slots and `v_ref_mps` is a finite speed >= 0 (None: not
        given): the constructor's check, and a step's for its overrides (before the step's fallback
        catches errors: a bad argument is the caller's to mend, not a braking step)."""
        if v_ref_mps is not None and not (np.isfinite(float(v_ref_mps)) and float(v_ref_mps) >= 0.0):
            raise ValueError(f"v_ref_mps = {v_ref_mps!r}: must be a finite speed >= 0 [m/s]")
        slots = self.layout.n_path_segments
        if path is not None and len(path.segments) > slots:
            n = len(path.segments)
            raise ValueError(f"the reference path has {n} pieces but the controller has n_path_segments = "
                             f"{slots} slots (raise it: MPPISettings / NLPSettings n_path_segments={n}, "
                             f"on the command line --setting n_path_segments={n})")

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            warn_caller(message)
            self._warned.add(key)

    def usable(self, obs: np.ndarray) -> np.ndarray:
        """(n,) bool: the rows (n, 5) that are finite with radius >= 0; the others are dropped with one
        warning (a bad perception row must not stop the control loop)."""
        good = np.all(np.isfinite(obs), axis=1) & (obs[:, 4] >= 0)
        if not good.all():
            self._warn_once("bad_rows", f"dropping {int((~good).sum())} perceived obstacle row(s) that are "
                                        "non-finite or have a negative radius, e.g. "
                                        f"{obs[~good][0].tolist()}")
        return good

    def params(self, x: np.ndarray, obstacles: np.ndarray, path: ReferencePath | None = None,
               v_ref_mps: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Nominal `p` and the obstacle rows it holds (`select_obstacles`). `path` and `v_ref_mps`
        override the task's for this call only."""
        obs, _ = self.select_obstacles(x, obstacles)
        return self.pack(obs, path, v_ref_mps), obs

    def select_obstacles(self, x: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rows the model holds -- usable ones (`usable`), at most the slot count, the most
        critical kept, in their given order -- and each one's index in `obstacles`."""
        rows = np.asarray(obstacles, dtype=float).reshape(-1, 5)
        usable = np.flatnonzero(self.usable(rows))
        kept = usable[most_critical_rows(x, rows[usable], self.layout.n_obstacles, self.vehicle, self.limits)]
        if len(kept) < len(usable) and self.layout.n_obstacles == 0:
            self._warn_once("no_slots", f"{len(usable)} obstacle rows perceived but the model has no "
                                        "obstacle slots (n_obstacles = 0): the controller is blind to them")
        elif len(kept) < len(usable):
            n = len(usable)
            self._warn_once("slots", f"{n} obstacle rows (circles) perceived but the model has {len(kept)} "
                                     "slots; keeping the most critical by TCPA (raise it: the settings' "
                                     f"n_obstacles={n}, on the command line --setting n_obstacles={n})")
        return rows[kept], kept

    def pack(self, obs: np.ndarray, path: ReferencePath | None = None,
             v_ref_mps: float | None = None) -> np.ndarray:
        """Nominal `p` holding the obstacle rows `obs` (at most the slot count)."""
        return self.layout.pack(vehicle=self.vehicle, limits=self.limits, weights=self.weights,
                                path=path or self.path, obstacles=obs,
                                v_ref_mps=self.v_ref_mps if v_ref_mps is None else float(v_ref_mps),
                                dt_s=self.dt_s)

    def braking_sequence(self, x: np.ndarray, horizon: int) -> np.ndarray:
        """Maximum braking with the steering held (T, nu), from the state's acceleration if finite."""
        xs = np.zeros(NX)
        xs[State.AX] = x[State.AX] if np.isfinite(x[State.AX]) else 0.0
        return longitudinal_mode(xs, braking_limit_mps2(self.vehicle, self.limits), horizon, self.dt_s,
                                 self.limits)
