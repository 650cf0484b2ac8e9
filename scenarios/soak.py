"""Soak: the plant and a controller in the loop for a long time on random situations; nothing may go
non-finite.

On a straight two-lane road the controller drives while, every few seconds, its reference speed jumps to a
random value (2-35 m/s), and obstacles appear at random lateral offsets 25-80 m ahead, static or crossing,
and disappear once passed. Random steering and acceleration disturbances are added to the controller's
commands (the "random commands" a plant must survive). Collisions are counted but allowed: the soak is about
numbers, not about driving well. Every plant state, command and applied input is checked for finiteness at
the plant rate; the result counts the steps, non-finite values, fallbacks and the worst solve time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from model.params import Limits
from model.path import ReferencePath
from model.vehicle import NX, Input, State

PLANT_DT_S, EVENT_EVERY_S = 1e-3, 4.0


@dataclass(frozen=True)
class SoakResult:
    mu: float
    sim_time_s: float
    control_steps: int
    non_finite: int  # plant states, commands or applied inputs that were NaN or inf
    fallbacks: int
    collisions: int  # control steps with an obstacle centre within 2 m of the car's CoG
    max_solve_ms: float
    wall_s: float


def soak(mu: float, duration_s: float = 2000.0, seed: int = 0, controller: str = "mmppi",
         samples: int = 2600, progress: Any = None) -> SoakResult:
    from mmppi.controller import MPPI, MultiModalMPPI
    from mmppi.settings import MPPISettings
    from scenarios.plant import DoubleTrackPlant
    from scenarios.prediction_params import prediction_vehicle

    rng = np.random.default_rng(seed)
    path = ReferencePath.straight(left_edge_m=5.25, right_edge_m=-1.75)
    cls = MultiModalMPPI if controller == "mmppi" else MPPI
    ctl = cls(MPPISettings(samples=samples, seed=seed), vehicle=prediction_vehicle(mu), path=path,
              v_ref_mps=20.0)
    plant, lim = DoubleTrackPlant(mu=mu), Limits()
    plant.reset(speed_mps=20.0)
    steps = round(ctl.settings.dt_s / PLANT_DT_S)
    cmd_steer = cmd_ax = 0.0
    obstacles = np.zeros((0, 5))
    bad = fallbacks = collisions = k = 0
    worst = 0.0
    wall0, next_event = time.perf_counter(), 0.0
    while plant.state.t_s < duration_s:
        st = plant.state
        if st.t_s >= next_event:
            next_event += EVENT_EVERY_S
            v_ref = float(rng.uniform(2.0, 35.0))
            obstacles = _random_obstacles(rng, st.x_m)
        obstacles = obstacles[obstacles[:, 0] > st.x_m - 10.0]  # passed ones disappear
        x = np.zeros(NX)
        x[[State.X, State.Y, State.PSI, State.VX, State.VY, State.R]] = (
            st.x_m, st.y_m, st.psi_rad, st.vx_mps, st.vy_mps, st.r_radps)
        x[State.THETA], x[State.DELTA], x[State.AX] = st.x_m, cmd_steer, cmd_ax
        plan = ctl.step(x, obstacles, v_ref_mps=v_ref)
        k += 1
        fallbacks += plan.fallback
        worst = max(worst, plan.timings_ms.get("total", 0.0))
        u = plan.u_applied + rng.normal(0.0, [0.2, 5.0])  # random command disturbances
        bad += int(not np.all(np.isfinite(plan.u_applied)))
        for _ in range(steps):
            cmd_steer = float(np.clip(cmd_steer + u[Input.DELTA_RATE] * PLANT_DT_S, -lim.max_steer_rad,
                                      lim.max_steer_rad))
            cmd_ax = float(np.clip(cmd_ax + u[Input.JERK] * PLANT_DT_S, lim.min_accel_mps2,
                                   lim.max_accel_mps2))
            plant.step(cmd_steer, cmd_ax)
        state = plant.state_vector
        bad += int(np.count_nonzero(~np.isfinite(state)))
        if not np.all(np.isfinite(state)):
            break
        if len(obstacles) and np.min(np.hypot(obstacles[:, 0] - state[0], obstacles[:, 1] - state[1])) < 2.0:
            collisions += 1
        if _off_road(state, path):
            plant.reset(x_m=state[0], y_m=0.0, psi_rad=0.0, speed_mps=min(max(abs(state[3]), 2.0), 20.0))
            plant.t_s = st.t_s + steps * PLANT_DT_S  # keep the clock running over the reset
        if progress and k % 2000 == 0:
            progress(f"  soak mu {mu}: t = {plant.state.t_s:7.1f} s, non-finite {bad}, fallbacks {fallbacks}")
    return SoakResult(mu, float(plant.state.t_s), k, bad, fallbacks, collisions, worst,
                      time.perf_counter() - wall0)


def _random_obstacles(rng: np.random.Generator, x_m: float) -> np.ndarray:
    """0-2 obstacles ahead: static in a random lane position, or crossing the road."""
    rows = []
    for _ in range(int(rng.integers(0, 3))):
        crossing = rng.random() < 0.3
        rows.append([x_m + rng.uniform(25.0, 80.0), rng.uniform(-1.0, 4.5) if not crossing else -8.0,
                     0.0, rng.uniform(2.0, 6.0) if crossing else 0.0, rng.uniform(0.3, 1.2)])
    return np.array(rows, dtype=float).reshape(-1, 5)


def _off_road(state: np.ndarray, path: ReferencePath) -> bool:
    """Far off the road or turned around: the soak puts the car back on the road (and keeps going)."""
    return not (path.right_edge_m - 3.0 < state[1] < path.left_edge_m + 3.0) or math.cos(state[2]) < 0.5
