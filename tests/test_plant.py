"""Validation of the double-track plant (scenarios/plant.py): skidpad, braking, understeer, robustness.

Every test drives the plant through its public interface at 1 kHz; simulated times are kept to a few
seconds. Measured numbers are printed (pytest -s) and documented in docs/plant.md.
"""

from __future__ import annotations

import ast
import math
import re
from pathlib import Path

import numpy as np
import pytest

from scenarios.actuators import SecondOrderActuator
from scenarios.plant import NS, WHEELS, DoubleTrackPlant, PlantIndex, footprint
from scenarios.plant_params import GRAVITY_MPS2, AbsParams, ChassisParams, PlantParams
from scenarios.tyre_mf import MagicFormula

G = GRAVITY_MPS2


def _skidpad_peak_ay(mu: float, speed_mps: float, steer_max_rad: float, duration_s: float) -> float:
    """Constant speed (P speed control), steer ramped slowly 0 -> steer_max: peak of the 0.2 s mean of a_y."""
    plant = DoubleTrackPlant(mu=mu)
    plant.reset(speed_mps=speed_mps)
    n = round(duration_s / plant.dt_s)
    ay = []
    for k in range(n):
        plant.step(steer_max_rad * k / n, 2.0 * (speed_mps - plant.state_vector[PlantIndex.VX]))
        if k % 10 == 0:
            ay.append(plant.state.ay_mps2)
    mean = np.convolve(ay, np.ones(20) / 20, "valid")
    assert plant.loss_of_control is None
    return float(mean.max())


@pytest.mark.parametrize(("mu", "speed_mps"), [(1.0, 20.0), (0.5, 14.0)])
def test_skidpad_peak_lateral_acceleration_within_10_percent_of_mu_g(mu, speed_mps):
    # ~40 m radius at the limit; ramp 0.025 rad/s is quasi-steady (yaw-mode time constants ~0.1 s).
    peak = _skidpad_peak_ay(mu, speed_mps, steer_max_rad=0.2, duration_s=8.0)
    ratio = peak / (mu * G)
    print(f"skidpad mu={mu}: peak a_y = {peak:.2f} m/s^2 = {ratio:.3f} mu g")
    assert 0.9 <= ratio <= 1.1


def _reference_stopping_distance(v0: float, mu: float, accel_cmd: float) -> float:
    """Point mass braking with the actuator's response a(t), capped at mu g: theory plus actuator lag."""
    act = SecondOrderActuator(PlantParams().accel, 0.001)
    v, x = v0, 0.0
    while v > 0:
        v += max(act.step(accel_cmd), -mu * G) * 0.001
        x += max(v, 0.0) * 0.001
    return x


@pytest.mark.parametrize("mu", [1.0, 0.5])
def test_full_braking_from_100_kmh_stops_close_to_theory_plus_actuator_lag(mu):
    v0 = 100 / 3.6
    plant = DoubleTrackPlant(mu=mu)
    plant.reset(speed_mps=v0)
    max_usage = 0.0
    while plant.state.speed_mps > 0.01 and plant.t_s < 10:
        plant.step(0.0, -11.0)
        if round(plant.t_s * 1000) % 50 == 0:
            max_usage = max(max_usage, plant.state.friction_usage.max())
    s = plant.state
    theory = v0**2 / (2 * mu * G)
    reference = _reference_stopping_distance(v0, mu, -11.0)
    print(f"braking mu={mu}: {s.x_m:.1f} m in {s.t_s:.2f} s; v^2/(2 mu g) = {theory:.1f} m, "
          f"with actuator lag {reference:.1f} m, ratio {s.x_m / reference:.3f}; lateral drift {s.y_m:.3f} m")
    # Tolerance -3 % / +8 %: the plant cannot beat mu g (drag helps by ~0.3 m/s^2 at 100 km/h), but loses
    # a few percent to the 0.66 brake split (front axle just below its peak at -11 m/s^2) and the ABS band
    # (works slightly below the peak slip).
    assert 0.97 * reference <= s.x_m <= 1.08 * reference
    assert abs(s.y_m) < 0.05 and abs(s.psi_rad) < 1e-3  # symmetric car brakes straight
    assert max_usage < 1.1


def test_abs_keeps_wheels_rolling_under_full_braking():
    plant = DoubleTrackPlant(mu=1.0)
    plant.reset(speed_mps=25.0)
    plant.advance(0.0, -11.0, 1.0)
    s = plant.state
    slip = s.wheel_speed_radps * plant.params.chassis.wheel_radius_m / s.vx_mps - 1
    print(f"slip under ABS braking at {s.vx_mps:.1f} m/s: {np.round(slip, 3)}")
    assert np.all(slip > -0.2) and np.all(slip < 0)


def _expected_understeer_gradient(params: PlantParams) -> float:
    """K_us = m / L (l_r / C_f - l_f / C_r) [rad / (m/s^2)] from the tyre's linear cornering stiffness at the
    static wheel loads (numerical slope of the Magic Formula, so its load sensitivity is included)."""
    ch = params.chassis
    mf = MagicFormula.from_params(params.tyre)
    fzf, fzr = ch.static_axle_loads_n
    da = 1e-5

    def axle_stiffness(fz_axle):
        return -2 * float(mf.forces(0.0, da, fz_axle / 2, 1.0)[1]) / da

    cf, cr = axle_stiffness(fzf), axle_stiffness(fzr)
    return ch.mass_kg / ch.wheelbase_m * (ch.lr_m / cf - ch.lf_m / cr)


def test_understeer_gradient_matches_the_sign_and_size_the_parameters_imply():
    params = PlantParams()
    k_expected = _expected_understeer_gradient(params)
    plant = DoubleTrackPlant(params, mu=1.0)
    v_ref, steer = 20.0, 0.01
    plant.reset(speed_mps=v_ref)
    for _ in range(3000):
        plant.step(steer, 2.0 * (v_ref - plant.state_vector[PlantIndex.VX]))
    s = plant.state
    wheelbase = params.chassis.wheelbase_m
    k_sim = (s.vx_mps * steer / s.r_radps - wheelbase) / s.vx_mps**2
    print(f"understeer gradient: expected {k_expected:.2e}, simulated {k_sim:.2e} rad/(m/s^2) "
          f"({math.degrees(k_sim) * G:.2f} deg/g); r = {s.r_radps:.4f}, v delta / L = "
          f"{s.vx_mps * steer / wheelbase:.4f} rad/s")
    assert k_expected > 0  # degressive cornering stiffness and a heavier front axle: understeer
    assert k_sim > 0
    assert k_sim == pytest.approx(k_expected, rel=0.5)  # plus Ackermann, drive-force and drag effects


def test_proportional_tyre_is_neutral_steer():
    params = PlantParams(tyre=PlantParams().tyre.replace(p_ky2=0.0))
    assert abs(_expected_understeer_gradient(params)) < 1e-6


def test_random_inputs_for_20_s_stay_finite(rng):
    mu = float(rng.uniform(0.3, 1.0))
    plant = DoubleTrackPlant(mu=mu)
    plant.reset(speed_mps=float(rng.uniform(0.0, 35.0)))
    for _ in range(400):  # 20 s in 50 ms control periods
        plant.advance(float(rng.uniform(-0.6, 0.6)), float(rng.uniform(-12.0, 5.0)), 0.05)
        x = plant.state_vector
        assert np.all(np.isfinite(x)), x
        if rng.uniform() < 0.05:
            plant.mu = float(rng.uniform(0.3, 1.0))
    s = plant.state
    assert all(np.all(np.isfinite(np.atleast_1d(getattr(s, f)))) for f in s.__dataclass_fields__)
    assert s.speed_mps < 60


def test_standstill_with_brake_and_steering_stays_at_rest():
    plant = DoubleTrackPlant(mu=1.0)
    plant.reset(x_m=3.0, y_m=-2.0, psi_rad=0.4, speed_mps=0.0)
    for steer in (0.5, -0.5, 0.0):
        plant.advance(steer, -11.0, 1.0)
    s = plant.state
    assert np.all(np.isfinite(plant.state_vector))
    assert s.speed_mps < 1e-9 and abs(s.r_radps) < 1e-9
    assert (s.x_m, s.y_m, s.psi_rad) == pytest.approx((3.0, -2.0, 0.4), abs=1e-9)
    assert s.steer_rad == pytest.approx(0.0, abs=1e-3)


def test_braking_to_a_stop_then_holding_stays_stopped():
    plant = DoubleTrackPlant(mu=1.0)
    plant.reset(speed_mps=8.0)
    plant.advance(0.2, -11.0, 2.0)
    x_stop = plant.state.x_m
    speeds = []
    for _ in range(20):
        plant.advance(0.2, -11.0, 0.1)
        speeds.append(plant.state.speed_mps)
    print(f"after the stop: max speed {max(speeds):.2e} m/s, creep {plant.state.x_m - x_stop:.3f} m")
    assert max(speeds[5:]) < 0.01
    assert abs(plant.state.x_m - x_stop) < 0.05


def test_a_step_that_lets_a_braked_car_creep_is_refused_and_the_largest_allowed_holds_still():
    with pytest.raises(ValueError, match="dt_s / chassis.wheel_speed_eps_radps"):
        PlantParams(dt_s=0.005)  # a 5 ms step crept 0.6 m in 10 s braked at rest
    with pytest.raises(ValueError, match="dt_s / chassis.wheel_speed_eps_radps"):
        PlantParams(chassis=ChassisParams(wheel_speed_eps_radps=0.2))
    plant = DoubleTrackPlant(PlantParams(dt_s=0.002), mu=1.0)
    plant.reset(speed_mps=10.0)
    plant.advance(0.0, -11.0, 3.0)
    x_stop = plant.state.x_m
    plant.advance(0.0, -11.0, 10.0)
    assert abs(plant.state.x_m - x_stop) < 1e-4


def test_advance_takes_a_whole_number_of_steps():
    plant = DoubleTrackPlant(mu=1.0)
    plant.reset(speed_mps=10.0)
    for bad in (-5.0, 0.0004, 0.0505):
        with pytest.raises(ValueError, match="whole number of plant steps"):
            plant.advance(0.0, 0.0, bad)
    plant.advance(0.0, 0.0, 0.05)
    assert plant.state.t_s == pytest.approx(0.05)


def test_a_lifted_wheel_reports_no_negative_load():
    plant = DoubleTrackPlant(mu=1.2)
    plant.reset(speed_mps=25.0)
    lowest = math.inf
    for k in range(3000):  # a hard turn-in with full braking on a grippy road
        plant.step(0.3 if k > 200 else 0.0, -11.0 if k > 400 else 0.0)
        lowest = min(lowest, float(plant.state.normal_load_n.min()))
    assert lowest >= 0.0


def test_pulling_away_from_rest():
    plant = DoubleTrackPlant(mu=1.0)
    plant.reset(speed_mps=0.0)
    plant.advance(0.0, 3.0, 2.0)
    s = plant.state
    assert 4.0 < s.vx_mps < 7.0 and np.all(np.isfinite(plant.state_vector))


def _wheel_slip(plant: DoubleTrackPlant) -> tuple[np.ndarray, np.ndarray]:
    """Per wheel: slip ratio |R_w omega - V_cx| / max(|V_cx|, 1 m/s) and surface speed R_w omega [m/s].

    V_cx is the wheel's own longitudinal contact-point velocity (the tyre model's slip definition): in a turn
    or a slide it differs from the car's speed, and a free-rolling wheel has zero slip by this measure."""
    s, ch = plant.state, plant.params.chassis
    x_w = np.array([ch.lf_m, ch.lf_m, -ch.lr_m, -ch.lr_m])
    y_w = np.array([ch.track_front_m, -ch.track_front_m, ch.track_rear_m, -ch.track_rear_m]) / 2
    vx_w, vy_w = s.vx_mps - s.r_radps * y_w, s.vy_mps + s.r_radps * x_w
    v_cx = vx_w * np.cos(s.wheel_steer_rad) + vy_w * np.sin(s.wheel_steer_rad)
    surface = s.wheel_speed_radps * ch.wheel_radius_m
    return np.abs(surface - v_cx) / np.maximum(np.abs(v_cx), 1.0), surface


@pytest.mark.parametrize("mu", [1.0, 0.3])
def test_full_throttle_from_standstill_keeps_the_driven_wheels_near_peak_slip(mu):
    plant = DoubleTrackPlant(mu=mu)
    plant.reset(speed_mps=0.0)
    full = plant.params.accel.max_value
    max_slip = max_excess = 0.0
    v_1s = 0.0
    for _ in range(1000):  # 10 s, checked every 10 ms
        plant.advance(0.0, full, 0.01)
        assert np.all(np.isfinite(plant.state_vector))
        if plant.t_s < 1.0 + 1e-9:  # the first second: the actuator and the tyres build up
            v_1s = plant.state.speed_mps
            continue
        slip, surface = _wheel_slip(plant)
        max_slip = max(max_slip, float(slip.max()))
        max_excess = max(max_excess, float((surface - plant.state.speed_mps).max()))
    v_10s = plant.state.speed_mps
    accel = (v_10s - v_1s) / 9.0
    ch = plant.params.chassis
    traction = mu * G * ch.lf_m / ch.wheelbase_m  # the rear (driven) axle's static share of mu m g
    print(f"full throttle from rest, mu={mu}: max wheel slip {max_slip:.3f}, max R omega - v "
          f"{max_excess:.2f} m/s, {v_10s:.1f} m/s after 10 s, mean accel {accel:.2f} m/s^2 "
          f"(rear axle mu g share {traction:.2f})")
    # Traction control holds the driven tyres inside its band, at most 1.25 kappa* (0.16 at mu = 1).
    assert max_slip < 0.25 and max_excess < 15.0
    if traction < full:  # traction-limited: the limiter must not throw traction away either
        assert 0.85 * traction < accel < 1.1 * traction


def test_engine_power_bounds_wheel_spin_without_traction_control():
    # With the slip limiter off, a spinning wheel settles where the engine power P = T omega no longer beats
    # the tyre's sliding force (the MF at large slip keeps sin(C_x pi / 2) = 0.53 of the peak): so
    # R_w omega <= P / (0.5 mu F_z,rear). A limit on the car's speed instead would let it spin up forever.
    params = PlantParams(abs=AbsParams(enabled=False))
    plant = DoubleTrackPlant(params, mu=0.3)
    plant.reset(speed_mps=0.0)
    ch = params.chassis
    bound = ch.max_drive_power_w / (0.5 * 0.3 * ch.static_axle_loads_n[1])
    surface = []
    for _ in range(10):
        plant.advance(0.0, params.accel.max_value, 1.0)
        surface.append(float(plant.state.wheel_speed_radps.max() * ch.wheel_radius_m))
    print(f"spin without traction control: R omega {np.round(surface, 1)} m/s; power bound {bound:.0f} m/s")
    assert max(surface) < bound and np.all(np.isfinite(plant.state_vector))


def test_brake_release_at_low_speed_does_not_spin_the_wheels_up():
    # Braking hard on ice at walking speed, then letting go: the wheels return to rolling; they must not be
    # flung forward by slip wound up while braking (the limiter acts down to standstill).
    for v0 in (1.5, 3.0):
        plant = DoubleTrackPlant(mu=0.3)
        plant.reset(speed_mps=v0)
        max_slip = 0.0
        for _ in range(150):
            plant.advance(0.0, -11.0 if plant.t_s < 0.1 * v0 else 0.0, 0.01)
            max_slip = max(max_slip, float(_wheel_slip(plant)[0].max()))
        print(f"brake and release from {v0} m/s on mu = 0.3: max wheel slip {max_slip:.3f}")
        assert max_slip < 0.3


@pytest.mark.parametrize("mu", [1.0, 0.3])
def test_random_commands_keep_wheel_speeds_bounded(mu):
    # Hostile driving from rest: random steer and accel/brake commands, each held 50 ms, bounds checked every
    # 10 ms. A fixed seed, so that a failure replays.
    rng = np.random.default_rng(7)
    plant = DoubleTrackPlant(mu=mu)
    plant.reset(speed_mps=0.0)
    max_slip = max_excess = 0.0
    for _ in range(600):  # 30 s
        steer, accel = float(rng.uniform(-0.6, 0.6)), float(rng.uniform(-4.0, 5.0))
        for _ in range(5):
            plant.advance(steer, accel, 0.01)
            assert np.all(np.isfinite(plant.state_vector))
            if plant.t_s > 1.0:
                slip, surface = _wheel_slip(plant)
                max_slip = max(max_slip, float(slip.max()))
                max_excess = max(max_excess, float((surface - plant.state.speed_mps).max()))
    s = plant.state
    print(f"random commands, mu={mu}: max wheel slip {max_slip:.3f}, max R omega - v {max_excess:.2f} m/s")
    assert max_slip < 1.0  # a locked wheel is 1; a driven one must not spin past twice the ground speed
    assert max_excess < 15.0
    assert all(np.all(np.isfinite(np.atleast_1d(getattr(s, f)))) for f in s.__dataclass_fields__)


_BAD = [math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("bad", _BAD)
@pytest.mark.parametrize(("method", "names"), [
    ("step", ("steer_cmd_rad", "accel_cmd_mps2")),
    ("advance", ("steer_cmd_rad", "accel_cmd_mps2", "duration_s")),
    ("reset", ("x_m", "y_m", "psi_rad", "speed_mps", "steer_rad", "accel_mps2")),
])
def test_non_finite_arguments_are_rejected_by_name_and_leave_the_state(method, names, bad):
    plant = DoubleTrackPlant()
    plant.reset(speed_mps=10.0)
    plant.advance(0.05, 0.5, 0.01)
    before, t_before = plant.state_vector, plant.t_s
    good = {"duration_s": 0.01, "speed_mps": 10.0}
    for name in names:
        args = {n: good.get(n, 0.0) for n in names}
        args[name] = bad
        with pytest.raises(ValueError, match=re.escape(f"{name} = {bad!r}")):
            getattr(plant, method)(**args)
        assert plant.t_s == t_before and np.array_equal(plant.state_vector, before)
    assert np.all(np.isfinite(plant.state_vector))


def test_actuator_rejects_non_finite_commands():
    act = SecondOrderActuator(PlantParams().accel, 0.001)
    for bad in _BAD:
        with pytest.raises(ValueError, match="command"):
            act.step(bad)
        with pytest.raises(ValueError, match="value"):
            act.reset(bad)
    assert act.value == 0.0


def test_fishhook_on_low_mu_spins_is_flagged_and_stays_finite():
    plant = DoubleTrackPlant(mu=0.3)
    plant.reset(speed_mps=30.0)
    plant.advance(0.1, 0.0, 1.0)
    plant.advance(-0.1, 0.0, 4.0)
    s = plant.state
    print(f"fishhook mu=0.3: loss of control at {plant.loss_of_control} s, final beta "
          f"{math.degrees(s.sideslip_rad):.0f} deg, speed {s.speed_mps:.1f} m/s")
    assert plant.loss_of_control is not None and 1.0 < plant.loss_of_control < 5.0
    assert np.all(np.isfinite(plant.state_vector))


def test_huge_steer_step_on_low_mu_stays_finite():
    # The plant understeers at the limit: a 0.55 rad step at 30 m/s on mu = 0.3 saturates the front axle
    # (the car ploughs) rather than spinning; it must stay finite and bounded either way.
    plant = DoubleTrackPlant(mu=0.3)
    plant.reset(speed_mps=30.0)
    plant.advance(0.55, 0.0, 3.0)
    plant.advance(0.55, -11.0, 2.0)
    s = plant.state
    assert np.all(np.isfinite(plant.state_vector)) and s.speed_mps < 30.0
    assert np.all(s.friction_usage < 1.2)


def test_no_loss_of_control_in_gentle_driving_and_reset_clears_it():
    plant = DoubleTrackPlant(mu=1.0)
    plant.reset(speed_mps=20.0)
    plant.advance(0.03, 0.5, 2.0)
    assert plant.loss_of_control is None
    plant.mu = 0.3
    plant.reset(speed_mps=30.0)
    plant.advance(0.1, 0.0, 1.0)
    plant.advance(-0.1, 0.0, 3.0)
    assert plant.loss_of_control is not None
    plant.reset(speed_mps=10.0)
    assert plant.loss_of_control is None


def test_state_fields_and_shapes():
    plant = DoubleTrackPlant()
    plant.reset(x_m=1.0, y_m=2.0, psi_rad=0.1, speed_mps=27.8)
    plant.advance(0.0, 0.0, 0.01)
    s = plant.state
    assert s.t_s == pytest.approx(0.01)
    assert plant.state_vector.shape == (NS,)
    for name in ("wheel_speed_radps", "wheel_steer_rad", "normal_load_n", "friction_usage"):
        assert getattr(s, name).shape == (len(WHEELS),)
    assert s.wheel_speed_radps == pytest.approx(27.8 / 0.344, rel=2e-3)
    assert s.normal_load_n.sum() == pytest.approx(1093.3 * G, rel=1e-6)
    assert s.x_m == pytest.approx(1.0 + 0.01 * 27.8 * math.cos(0.1), abs=1e-3)
    with pytest.raises(ValueError, match="mu"):
        plant.mu = 0.0


def test_ackermann_inner_wheel_steers_more():
    plant = DoubleTrackPlant()
    plant.reset(speed_mps=5.0, steer_rad=0.3)
    s = plant.state
    ch = plant.params.chassis
    d_left, d_right = s.wheel_steer_rad[:2]
    assert d_left > 0.3 > d_right
    cot = 1 / math.tan(d_right) - 1 / math.tan(d_left)
    assert cot == pytest.approx(ch.track_front_m / ch.wheelbase_m, rel=1e-9)


def test_footprint_corners():
    ch = ChassisParams()
    corners = footprint(10.0, 5.0, math.pi / 2, ch)
    assert corners.shape == (4, 2)
    assert corners[0] == pytest.approx([10.0 - ch.width_m / 2, 5.0 + ch.length_m / 2])
    assert corners.mean(axis=0) == pytest.approx([10.0, 5.0])
    plant = DoubleTrackPlant()
    plant.reset(x_m=1.0, psi_rad=0.0)
    assert plant.footprint()[:, 0].max() == pytest.approx(1.0 + ch.length_m / 2)


def test_plant_is_independent_of_the_prediction_model():
    root = Path(__file__).resolve().parents[1] / "scenarios"
    for name in ("plant.py", "tyre_mf.py", "actuators.py", "plant_params.py", "commonroad_plant.py"):
        tree = ast.parse((root / name).read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                assert not (node.module or "").startswith("model"), (name, node.module)
            elif isinstance(node, ast.Import):
                assert not any(a.name.startswith("model") for a in node.names), name
