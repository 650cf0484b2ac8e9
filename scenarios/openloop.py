"""Open-loop manoeuvres of the prediction model: a model summary and a figure (what `make demo` shows
until the closed loop exists).

The manoeuvre is an input sequence (steer rate, jerk) rolled through `step` with the CasADi reference
backend; it shows the Fiala saturation (lateral acceleration capped near mu g), the friction-circle
coupling under braking, and which cost terms respond.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from model import Limits, VehicleParams, build_step
from model.cost import TERMS
from model.params import GRAVITY_MPS2
from model.vehicle import NU, Input, State


@dataclass(frozen=True)
class OpenLoopRun:
    label: str
    mu: float
    t_s: np.ndarray  # (T+1,)
    x: np.ndarray  # (T+1, NX)
    u: np.ndarray  # (T, NU)
    terms: np.ndarray  # (T, n_terms) weighted cost per step
    ay_mps2: np.ndarray  # (T,) lateral acceleration at each post-step state


def lane_change_inputs(steps: int, dt_s: float, steer_amplitude_rad: float, brake_at_s: float | None,
                       limits: Limits, period_s: float = 2.0) -> np.ndarray:
    """Steer rate of delta(t) = A sin(2 pi t / period) for one period (a lane change), then straight;
    optionally a jerk-limited ramp to full braking from brake_at_s. Clipped to the rate limits."""
    t = np.arange(steps) * dt_s
    u = np.zeros((steps, NU))
    on = t < period_s
    omega = 2 * np.pi / period_s
    u[on, Input.DELTA_RATE] = steer_amplitude_rad * omega * np.cos(omega * t[on])
    if brake_at_s is not None:
        ramp = (t >= brake_at_s) & (t < brake_at_s - limits.min_accel_mps2 / limits.max_jerk_mps3)
        u[ramp, Input.JERK] = -limits.max_jerk_mps3
    hi = np.array([limits.max_steer_rate_radps, limits.max_jerk_mps3])
    return np.clip(u, -hi, hi)


def run_openloop(label: str, u: np.ndarray, mu: float, speed_mps: float = 25.0,
                 dt_s: float = 0.05) -> OpenLoopRun:
    sm = build_step(n_obstacles=2)
    veh = VehicleParams(mu=mu)
    p = sm.default_p(vehicle=veh, v_ref_mps=speed_mps, dt_s=dt_s)
    x = sm.x0_example(speed_mps)
    xs, terms, ay = [x], [], []
    for k, uk in enumerate(u):
        terms.append(np.asarray(sm.breakdown(x, uk, k, p)).ravel())
        x_prev, x = x, sm(x, uk, k, p)[0]
        # lateral acceleration from the velocity change over the step (body frame, small-angle)
        ay.append((x[State.VY] - x_prev[State.VY]) / dt_s + x[State.VX] * x[State.R])
        xs.append(x)
    return OpenLoopRun(label, mu, np.arange(len(xs)) * dt_s, np.array(xs), u, np.array(terms), np.array(ay))


def model_summary() -> str:
    from scenarios.prediction_params import prediction_vehicle

    sm = build_step(n_obstacles=2)
    # the parameters the closed loops use (the plant car's body, the identified stiffnesses), not
    # `VehicleParams`' generic defaults
    veh, lim = prediction_vehicle(1.0), Limits()
    lines = [
        "mmppi prediction model",
        f"  states  : {[s.name for s in State]}",
        f"  inputs  : {[i.name for i in Input]}",
        "  vehicle : (the closed loops' default, --vehicle identified)",
        f"            m = {veh.mass_kg} kg, Iz = {veh.yaw_inertia_kgm2} kg m^2, lf = {veh.lf_m} m, "
        f"lr = {veh.lr_m} m, C_f = {veh.cornering_stiffness_front_npr / 1e3:.1f} kN/rad, "
        f"C_r = {veh.cornering_stiffness_rear_npr / 1e3:.1f} kN/rad",
        f"  limits  : |delta| <= {lim.max_steer_rad} rad, ax in [{lim.min_accel_mps2}, "
        f"{lim.max_accel_mps2}] m/s^2, friction safety {lim.friction_safety}",
        f"  cost    : {len(TERMS)} terms {list(TERMS)}",
        f"  step    : {sm.fn.n_instructions()} SX instructions, {sm.layout.describe()}",
    ]
    return "\n".join(lines)


def plot_openloop(runs: list[OpenLoopRun], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(11, 9))
    ax_xy, ax_v, ax_d, ax_ay, ax_beta, ax_cost = axes.ravel()
    for run in runs:
        x, t = run.x, run.t_s
        ax_xy.plot(x[:, State.X], x[:, State.Y], label=run.label)
        ax_v.plot(t, x[:, State.VX] * 3.6)
        ax_d.plot(t, np.degrees(x[:, State.DELTA]))
        ax_ay.plot(t[1:], run.ay_mps2 / (run.mu * GRAVITY_MPS2))
        ax_beta.plot(t, np.degrees(np.arctan2(x[:, State.VY], np.maximum(x[:, State.VX], 1.0))))
        ax_cost.plot(t[1:], run.terms.sum(axis=1))
    ax_xy.set(xlabel="X [m]", ylabel="Y [m]", title="path (open loop)")
    ax_xy.legend(fontsize=8)
    ax_v.set(xlabel="t [s]", ylabel="speed [km/h]")
    ax_d.set(xlabel="t [s]", ylabel="steer angle [deg]")
    ax_ay.axhline(1.0, color="k", lw=0.8, ls="--")
    ax_ay.axhline(-1.0, color="k", lw=0.8, ls="--")
    ax_ay.set(xlabel="t [s]", ylabel="a_y / (mu g)", title="friction use (lateral)")
    ax_beta.set(xlabel="t [s]", ylabel="sideslip [deg]")
    ax_cost.set(xlabel="t [s]", ylabel="stage cost", yscale="symlog")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def openloop_demo(out_dir: Path) -> Path:
    """Print the model summary, run three open-loop lane changes and save the figure."""
    print(model_summary())
    lim, dt, steps = Limits(), 0.05, 80
    steer = lane_change_inputs(steps, dt, 0.06, None, lim)
    steer_brake = lane_change_inputs(steps, dt, 0.06, 0.5, lim)
    runs = [
        run_openloop("lane change, mu = 1.0", steer, mu=1.0),
        run_openloop("lane change, mu = 0.4", steer, mu=0.4),
        run_openloop("lane change + full brake, mu = 1.0", steer_brake, mu=1.0),
    ]
    for run in runs:
        peak = np.abs(run.ay_mps2).max() / (run.mu * GRAVITY_MPS2)
        # the speed over ground and the heading change: a car that spun slides on backwards (vx < 0)
        speed = np.hypot(run.x[-1, State.VX], run.x[-1, State.VY])
        heading = np.degrees(run.x[-1, State.PSI] - run.x[0, State.PSI])
        print(f"  {run.label:38s} peak |a_y| = {peak:4.2f} mu g, final speed {speed * 3.6:5.1f} km/h, "
              f"heading {heading:+6.1f} deg{' (spun)' if abs(heading) > 90 else ''}, total cost "
              f"{run.terms.sum():9.1f}")
    path = plot_openloop(runs, out_dir / "openloop.png")
    print(f"figure: {path}")
    return path
