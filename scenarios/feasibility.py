"""Open-loop plant probes of a scenario's stated facts ("a full stop is feasible", "holding speed collides").

A probe drives the plant straight at the scenario speed (a proportional speed hold) until the obstacles
are revealed (checked at the 20 Hz control instants, as in the closed loop), then — from that control
instant on, as a controller in lockstep would — applies one action until the end:

* `brake`: the strongest braking any controller here can command — jerk-limited (`Limits.max_jerk_mps3`)
  ramp to `Limits.min_accel_mps2` (-9 m/s^2), steering straight;
* `hold`: keep the speed, steering straight;
* `accel`: jerk-limited ramp to `Limits.max_accel_mps2`, steering straight;
* `evade`: the analytical evasive manoeuvre of the MMPPI evasive mode (`mmppi.modes.evasive_mode`, planned
  once at the reveal around the first obstacle, 4 s long, braking with the friction it leaves), its rates
  integrated into the commands;
* `swerve`: the same lateral manoeuvre with the whole friction budget lateral and the speed held (a lane
  change at speed, no braking).

The outcome says whether an ego collision circle touched an obstacle's true shape, the smallest
clearance, and where the car stopped. `tests/test_scenarios.py` checks each scenario's facts with it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.params import Limits, VehicleParams
from scenarios.catalog import Scenario
from scenarios.closed_loop import CONTROL_DT_S
from scenarios.metrics import clearance_m

ACTIONS = ("brake", "hold", "accel", "evade", "swerve")
EVADE_STEPS = 80


@dataclass(frozen=True)
class ProbeOutcome:
    action: str
    collision: bool
    min_clearance_m: float
    stopped: bool
    reveal_s: float | None
    end_x_m: float
    loss_of_control: bool = False


def probe(scenario: Scenario, action: str, duration_s: float | None = None) -> ProbeOutcome:
    """Run the plant open loop with `action` from the reveal on (module docstring)."""
    from scenarios.plant import DoubleTrackPlant

    if action not in ACTIONS:
        raise ValueError(f"action must be one of {ACTIONS}, got {action!r}")
    lim, veh = Limits(), VehicleParams(mu=scenario.mu)
    plant = DoubleTrackPlant(mu=scenario.mu)
    x0, y0, psi0 = (float(v) for v in scenario.path.point(0.0))
    plant.reset(x_m=x0 - math.sin(psi0) * scenario.ego_y_m, y_m=y0 + math.cos(psi0) * scenario.ego_y_m,
                psi_rad=psi0, speed_mps=scenario.speed_mps)
    perception = scenario.perception()
    dt = 1e-3  # the plant step
    react_at, cmd, steer, evade = None, 0.0, 0.0, None
    clearance, collision = math.inf, False
    steps = int((duration_s or scenario.duration_s) / dt)
    for i in range(steps):
        st = plant.state
        if react_at is None and i % round(CONTROL_DT_S / dt) == 0:
            seen = perception.perceive(st.t_s, np.array([st.x_m, st.y_m]), st.psi_rad, st.speed_mps)
            if len(seen):
                react_at = st.t_s
                if action in ("evade", "swerve"):
                    share = 0.8 if action == "evade" else 0.999
                    evade = _evasive_rates(st, cmd, seen[0], scenario, veh, lim, share)
        hold = float(np.clip(0.5 * (scenario.speed_mps - st.vx_mps), -2.0, 2.0))
        if react_at is None or st.t_s < react_at or action == "hold":
            cmd = hold
        elif action in ("evade", "swerve"):
            k = min(int((st.t_s - react_at) / CONTROL_DT_S), EVADE_STEPS - 1)
            steer = float(np.clip(steer + evade[k, 0] * dt, -lim.max_steer_rad, lim.max_steer_rad))
            cmd = hold if action == "swerve" else float(np.clip(cmd + evade[k, 1] * dt, lim.min_accel_mps2,
                                                                 lim.max_accel_mps2))
        else:
            target = lim.min_accel_mps2 if action == "brake" else lim.max_accel_mps2
            cmd += float(np.clip(target - cmd, -lim.max_jerk_mps3 * dt, lim.max_jerk_mps3 * dt))
        plant.step(steer, cmd)
        if i % 5 == 4:
            st = plant.state
            gap = clearance_m(st.x_m, st.y_m, st.psi_rad, st.t_s, scenario.obstacles, veh)
            clearance = min(clearance, gap)
            collision |= gap < 0
    st = plant.state
    return ProbeOutcome(action, collision, clearance, st.speed_mps < 0.1, react_at, st.x_m,
                        plant.loss_of_control is not None)


def _evasive_rates(st, ax_cmd: float, obstacle: np.ndarray, scenario: Scenario, veh: VehicleParams,
                   lim: Limits, lateral_share: float) -> np.ndarray:
    from mmppi.modes import evasive_mode
    from model.vehicle import NX, State

    x = np.zeros(NX)
    x[[State.X, State.Y, State.PSI, State.VX, State.VY, State.R]] = (st.x_m, st.y_m, st.psi_rad, st.vx_mps,
                                                                     st.vy_mps, st.r_radps)
    x[State.THETA] = scenario.path.project(st.x_m, st.y_m, st.x_m)
    x[State.AX] = ax_cmd
    u, _ = evasive_mode(x, obstacle, scenario.path, veh, lim, EVADE_STEPS, CONTROL_DT_S, lateral_share)
    return u
