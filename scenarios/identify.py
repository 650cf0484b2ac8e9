"""Tyre identification by quasi-steady-state circular driving (`mmppi identify`), as the paper does.

The plant (the double-track car with Magic-Formula tyres) drives at constant speed while its steering
angle rises slowly (`ramp_degps`, road wheel) from straight ahead until the car saturates (the yaw rate
stops rising or the sideslip exceeds 8 deg), at each road friction of interest. A P controller on the
acceleration command holds the speed. Kept: the samples where the car is quasi-steady (|dr/dt| and
|dbeta/dt| small). From each: lateral acceleration, yaw rate, sideslip, steering angle, and the axle slip
angles of the single-track model,

    alpha_f = delta - atan((v_y + l_f r) / v_x),   alpha_r = -atan((v_y - l_r r) / v_x),

and the axle lateral forces of the steady-state equilibrium (no yaw acceleration),

    F_yr = m a_y l_f / L,   F_yf = m a_y l_r / (L cos delta).

`scipy.optimize.least_squares` then fits the prediction model's Fiala axle curve (`model.tyre`,
F_y,max = mu F_z at the static axle load) to both axles at all frictions at once: the cornering stiffness
of each axle (shared by all frictions: the plant's stiffness does not depend on mu) and, per friction, the
effective peak friction mu_fit. The fitted stiffnesses include what the copied slope does not see: the
lateral load transfer onto the outer tyres and the Magic Formula's load sensitivity; mu_fit / mu says how
much of the road's friction the axle reaches.

`write_vehicle_toml` writes the stiffnesses as a vehicle file for `--vehicle` (docs/files.md); the
friction stays the road's (the file has no `mu`), and the fitted ratios are in its comments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from model.params import GRAVITY_MPS2

#: quasi-steady: |dr/dt| below this [rad/s^2] and |dbeta/dt| below this [rad/s]
STEADY_YAW_ACCEL, STEADY_SIDESLIP_RATE = 0.05, 0.01
#: a ramp ends when the sideslip exceeds this [rad]
SATURATED_SIDESLIP_RAD = math.radians(8.0)
#: a ramp must reach this share of mu g: below it the tyres were far from their limit and the peak friction
#: is not identifiable (at low speed the kinematic sideslip l_r delta / L passes 8 deg first: at 4 m/s the
#: ramp stopped at 0.16 mu g and the fit ran to its bound, 2.0 mu, with no warning)
MIN_SATURATION_SHARE = 0.75


@dataclass(frozen=True)
class Manoeuvre:
    """Quasi-steady samples of one constant-speed steering ramp at road friction `mu`."""

    mu: float
    speed_mps: float
    steer_rad: np.ndarray
    ay_mps2: np.ndarray
    r_radps: np.ndarray
    sideslip_rad: np.ndarray
    alpha_front_rad: np.ndarray
    alpha_rear_rad: np.ndarray
    fy_front_n: np.ndarray
    fy_rear_n: np.ndarray


def circular_ramp(mu: float, speed_mps: float = 15.0, ramp_degps: float = 0.5, max_time_s: float = 120.0,
                  plant_params: Any = None, sample_every_s: float = 0.05) -> Manoeuvre:
    """Drive the plant through one steering ramp at constant speed; the quasi-steady samples."""
    from scenarios.plant import DoubleTrackPlant
    from scenarios.plant_params import PlantParams

    params = plant_params or PlantParams()
    ch = params.chassis
    plant = DoubleTrackPlant(params, mu=mu)
    plant.reset(speed_mps=speed_mps)
    dt, every = plant.dt_s, max(1, round(sample_every_s / plant.dt_s))
    rate = math.radians(ramp_degps)
    rows, k = [], 0
    while plant.t_s < max_time_s:
        st = plant.state
        steer_cmd = rate * plant.t_s
        ax_cmd = 2.0 * (speed_mps - st.speed_mps)  # hold the speed (drag, cornering resistance)
        plant.step(steer_cmd, ax_cmd)
        k += 1
        if k % every == 0:
            st = plant.state
            rows.append((st.t_s, st.steer_rad, st.ay_mps2, st.r_radps, st.sideslip_rad, st.vx_mps, st.vy_mps))
            if abs(st.sideslip_rad) > SATURATED_SIDESLIP_RAD or plant.loss_of_control is not None:
                break
            if len(rows) > 40 and rows[-1][3] < max(r[3] for r in rows[:-20]) - 1e-3:
                break  # the yaw rate has passed its peak: saturated
    a = np.array(rows)
    t, steer, ay, r, beta, vx, vy = a.T
    dr, db = np.gradient(r, t), np.gradient(beta, t)
    steady = (np.abs(dr) < STEADY_YAW_ACCEL) & (np.abs(db) < STEADY_SIDESLIP_RATE) & (t > 1.0)
    if dt <= 0 or steady.sum() < 10:
        raise RuntimeError(f"mu {mu}: only {int(steady.sum())} quasi-steady samples; slow the ramp")
    steer, ay, r, beta, vx, vy = (v[steady] for v in (steer, ay, r, beta, vx, vy))
    L = ch.lf_m + ch.lr_m
    alpha_f = steer - np.arctan2(vy + ch.lf_m * r, vx)
    alpha_r = -np.arctan2(vy - ch.lr_m * r, vx)
    fy_r = ch.mass_kg * ay * ch.lf_m / L
    fy_f = ch.mass_kg * ay * ch.lr_m / (L * np.cos(steer))
    return Manoeuvre(mu, speed_mps, steer, ay, r, beta, alpha_f, alpha_r, fy_f, fy_r)


def fiala(alpha: np.ndarray, c_alpha: float, fy_max: float) -> np.ndarray:
    """`model.tyre.fiala_lateral_force` in numpy, for alpha = delta - atan(...) (F_y ~ +C alpha):
    F = F_max sign(alpha) w (3 - 3 w + w^2), w = min(C |tan alpha| / (3 F_max), 1)."""
    alpha = np.asarray(alpha, dtype=float)
    w = np.minimum(c_alpha * np.abs(np.tan(alpha)) / (3.0 * fy_max), 1.0)
    return fy_max * np.sign(alpha) * (w * (3.0 + w * (w - 3.0)))


@dataclass(frozen=True)
class Identified:
    """Fitted axle cornering stiffnesses [N/rad], the effective peak friction per road friction, and the
    RMS force residual of the fit relative to the largest force, per axle."""

    cornering_stiffness_front_npr: float
    cornering_stiffness_rear_npr: float
    mu_fit: dict[float, float]
    rms_rel_front: float
    rms_rel_rear: float


def fit_fiala(runs: list[Manoeuvre], plant_params: Any = None) -> Identified:
    """Least-squares Fiala fit of both axles over all runs (module docstring)."""
    from scipy.optimize import least_squares

    from scenarios.plant_params import PlantParams

    ch = (plant_params or PlantParams()).chassis
    fzf, fzr = ch.static_axle_loads_n
    scale = max(float(np.abs(np.r_[tuple(m.fy_front_n for m in runs)]).max()), 1.0)

    def residual(theta: np.ndarray) -> np.ndarray:
        cf, cr = theta[0] * 1e5, theta[1] * 1e5
        res = []
        for m, mu in zip(runs, theta[2:], strict=True):
            res.append((fiala(m.alpha_front_rad, cf, mu * fzf) - m.fy_front_n) / scale)
            res.append((fiala(m.alpha_rear_rad, cr, mu * fzr) - m.fy_rear_n) / scale)
        return np.concatenate(res)

    theta0 = np.r_[1.0, 1.0, [m.mu for m in runs]]
    sol = least_squares(residual, theta0, bounds=(np.r_[0.05, 0.05, [0.05] * len(runs)],
                                                   np.r_[10.0, 10.0, [2.0] * len(runs)]))
    cf, cr = sol.x[0] * 1e5, sol.x[1] * 1e5
    mu_fit = {m.mu: float(v) for m, v in zip(runs, sol.x[2:], strict=True)}
    rf = np.concatenate([fiala(m.alpha_front_rad, cf, mu_fit[m.mu] * fzf) - m.fy_front_n for m in runs])
    rr = np.concatenate([fiala(m.alpha_rear_rad, cr, mu_fit[m.mu] * fzr) - m.fy_rear_n for m in runs])
    return Identified(float(cf), float(cr), mu_fit, float(np.sqrt(np.mean(rf ** 2)) / scale),
                      float(np.sqrt(np.mean(rr ** 2)) / scale))


def identify(mus: tuple[float, ...] = (1.0, 0.5), speed_mps: float = 15.0, ramp_degps: float = 0.5,
             progress: Any = None) -> tuple[Identified, list[Manoeuvre]]:
    """Run the ramps and fit; `progress(text)` after each ramp. A ramp that stops below
    `MIN_SATURATION_SHARE` mu g is a ValueError (the peak friction would be a guess)."""
    runs = []
    for mu in mus:
        runs.append(circular_ramp(mu, speed_mps, ramp_degps))
        m = runs[-1]
        reached = float(np.abs(m.ay_mps2).max()) / (mu * GRAVITY_MPS2)
        if reached < MIN_SATURATION_SHARE:
            raise ValueError(f"mu {mu:g} at {speed_mps:g} m/s: the ramp reached a_y = "
                             f"{np.abs(m.ay_mps2).max():.2f} m/s^2, {reached:.2f} mu g, when it stopped "
                             f"(sideslip {math.degrees(np.abs(m.sideslip_rad).max()):.1f} deg): the tyres "
                             f"did not approach their limit (>= {MIN_SATURATION_SHARE} mu g needed), so the "
                             "peak friction cannot be fitted; use a higher --speed")
        if progress:
            progress(f"  mu {mu:.2f}: {len(m.ay_mps2)} quasi-steady samples, a_y up to {m.ay_mps2.max():.2f} "
                     f"m/s^2, sideslip up to {math.degrees(np.abs(m.sideslip_rad).max()):.1f} deg")
    return fit_fiala(runs), runs


def write_vehicle_toml(path: str | Path, ident: Identified, speed_mps: float, ramp_degps: float) -> Path:
    """A vehicle file (`--vehicle`) with the identified axle stiffnesses."""
    from scenarios.plant_params import PlantParams
    from scenarios.prediction_params import axle_cornering_stiffness_npr

    cf0, cr0 = axle_cornering_stiffness_npr(PlantParams())
    ratios = ", ".join(f"mu {mu:g}: {v / mu:.3f}" for mu, v in sorted(ident.mu_fit.items()))
    text = (f"# Identified by `mmppi identify` (scenarios/identify.py): constant-speed steering ramps at "
            f"{speed_mps:g} m/s, {ramp_degps:g} deg/s,\n"
            f"# at road friction {', '.join(f'{m:g}' for m in sorted(ident.mu_fit))}; Fiala fit RMS residual "
            f"{100 * ident.rms_rel_front:.1f} % (front), {100 * ident.rms_rel_rear:.1f} % (rear) of the "
            "largest force.\n"
            f"# The copied slope (plant-slope) would be {cf0:.0f} / {cr0:.0f} N/rad.\n"
            f"# Effective peak friction / road friction: {ratios} (not applied: the prediction model keeps "
            "the road's mu).\n"
            "[vehicle]\n"
            f"cornering_stiffness_front_npr = {ident.cornering_stiffness_front_npr:.1f}\n"
            f"cornering_stiffness_rear_npr = {ident.cornering_stiffness_rear_npr:.1f}\n")
    out = Path(path)
    out.write_text(text)
    return out


def steady_state_curves(veh: Any, mu: float, speed_mps: float,
                        steer_rad: np.ndarray) -> dict[str, np.ndarray]:
    """Steady-state a_y and sideslip of the single-track prediction model (Fiala axles, static loads) at
    the given steering angles: the force balance solved for (beta, r) at each angle."""
    from scipy.optimize import fsolve

    L = veh.lf_m + veh.lr_m
    fzf, fzr = veh.mass_kg * GRAVITY_MPS2 * veh.lr_m / L, veh.mass_kg * GRAVITY_MPS2 * veh.lf_m / L
    ay, beta = [], []
    guess = np.zeros(2)
    for d in steer_rad:
        def eq(z: np.ndarray, d: float = d) -> np.ndarray:
            b, r = z
            vx, vy = speed_mps * math.cos(b), speed_mps * math.sin(b)
            ff = fiala(np.array(d - math.atan2(vy + veh.lf_m * r, vx)), veh.cornering_stiffness_front_npr,
                       mu * fzf)
            fr = fiala(np.array(-math.atan2(vy - veh.lr_m * r, vx)), veh.cornering_stiffness_rear_npr,
                       mu * fzr)
            return np.array([(ff * math.cos(d) + fr) / veh.mass_kg - r * vx,
                             (ff * math.cos(d) * veh.lf_m - fr * veh.lr_m) / 1e3])
        guess = fsolve(eq, guess)
        ay.append(guess[1] * speed_mps * math.cos(guess[0]))
        beta.append(guess[0])
    return {"ay_mps2": np.array(ay), "sideslip_rad": np.array(beta)}


def identified_vehicle(ident: Identified, mu: float) -> Any:
    """The prediction vehicle on friction mu with the identified stiffnesses."""
    import dataclasses

    from scenarios.prediction_params import slope_vehicle

    return dataclasses.replace(slope_vehicle(mu),
                               cornering_stiffness_front_npr=ident.cornering_stiffness_front_npr,
                               cornering_stiffness_rear_npr=ident.cornering_stiffness_rear_npr)


def curve_errors(ident: Identified, runs: list[Manoeuvre]) -> dict[float, dict[str, dict[str, float]]]:
    """Per road friction, for the identified and the copied ("plant-slope") stiffnesses, both with the road's
    mu: RMS and max error of the prediction model's steady-state a_y [m/s^2] and sideslip [deg] against the
    plant's, at the plant's quasi-steady samples."""
    from scenarios.prediction_params import slope_vehicle

    out: dict[float, dict[str, dict[str, float]]] = {}
    for m in runs:
        sel = slice(None, None, max(1, len(m.steer_rad) // 60))
        out[m.mu] = {}
        for name, veh in (("identified", identified_vehicle(ident, m.mu)),
                          ("plant-slope", slope_vehicle(m.mu))):
            c = steady_state_curves(veh, m.mu, m.speed_mps, m.steer_rad[sel])
            e_ay, e_b = c["ay_mps2"] - m.ay_mps2[sel], np.degrees(c["sideslip_rad"] - m.sideslip_rad[sel])
            out[m.mu][name] = {"ay_rms": float(np.sqrt(np.mean(e_ay ** 2))),
                               "ay_max": float(np.abs(e_ay).max()),
                               "beta_rms_deg": float(np.sqrt(np.mean(e_b ** 2))),
                               "beta_max_deg": float(np.abs(e_b).max())}
    return out


def plot_identification(ident: Identified, runs: list[Manoeuvre], path: str | Path) -> Path:
    """The plant's quasi-steady a_y against steering and sideslip against a_y, with the prediction model's
    curves for the identified and the copied stiffnesses; the axle forces against slip with the fits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from scenarios.plant_params import PlantParams
    from scenarios.prediction_params import slope_vehicle

    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(15, 4.5))
    fzf, fzr = PlantParams().chassis.static_axle_loads_n
    for m, colour in zip(runs, ("tab:blue", "tab:red", "tab:green", "tab:purple"), strict=False):
        a1.plot(np.degrees(m.steer_rad), m.ay_mps2, ".", color=colour, ms=2, label=f"plant, mu {m.mu:g}")
        a2.plot(m.ay_mps2, np.degrees(m.sideslip_rad), ".", color=colour, ms=2)
        for name, veh, ls in (("identified", identified_vehicle(ident, m.mu), "-"),
                              ("plant-slope", slope_vehicle(m.mu), "--")):
            c = steady_state_curves(veh, m.mu, m.speed_mps, m.steer_rad[::5])
            a1.plot(np.degrees(m.steer_rad[::5]), c["ay_mps2"], ls, color=colour, label=f"model {name}")
            a2.plot(c["ay_mps2"], np.degrees(c["sideslip_rad"]), ls, color=colour)
        a3.plot(np.degrees(m.alpha_front_rad), m.fy_front_n, ".", color=colour, ms=2)
        a3.plot(np.degrees(m.alpha_rear_rad), m.fy_rear_n, "x", color=colour, ms=2)
        alpha = np.linspace(0, max(m.alpha_front_rad.max(), m.alpha_rear_rad.max()), 100)
        mu_fit = ident.mu_fit[m.mu]
        a3.plot(np.degrees(alpha), fiala(alpha, ident.cornering_stiffness_front_npr, mu_fit * fzf), "-",
                color=colour)
        a3.plot(np.degrees(alpha), fiala(alpha, ident.cornering_stiffness_rear_npr, mu_fit * fzr), ":",
                color=colour)
    a1.set(xlabel="road-wheel steering [deg]", ylabel="a_y [m/s^2]",
           title="steady state: a_y against steering")
    a1.legend(fontsize=7)
    a2.set(xlabel="a_y [m/s^2]", ylabel="sideslip [deg]", title="sideslip against a_y")
    a3.set(xlabel="axle slip angle [deg]", ylabel="axle F_y [N]",
           title="axle forces (. front, x rear) and the Fiala fits")
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


__all__ = ["Identified", "Manoeuvre", "circular_ramp", "curve_errors", "fiala", "fit_fiala",
           "identified_vehicle", "identify", "plot_identification", "steady_state_curves",
           "write_vehicle_toml"]
