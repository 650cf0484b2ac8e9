"""Plant components: actuators (second-order step response, limits, dead time), Magic-Formula tyre, params."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenarios.actuators import SecondOrderActuator
from scenarios.plant_params import ActuatorParams, ChassisParams, PlantParams, TyreParams
from scenarios.tyre_mf import MagicFormula

DT = 0.001


def _response(params: ActuatorParams, command: float, duration_s: float) -> np.ndarray:
    act = SecondOrderActuator(params, DT)
    return np.array([act.step(command) for _ in range(round(duration_s / DT))])


@pytest.mark.parametrize("zeta", [0.5, 0.8])
def test_small_step_overshoot_follows_the_damping_ratio(zeta):
    params = ActuatorParams(natural_freq_radps=15.0, damping_ratio=zeta, rate_limit_per_s=10.0,
                            min_value=-1.0, max_value=1.0)
    y = _response(params, 0.01, 2.0)
    overshoot = y.max() / 0.01 - 1
    expected = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    t_peak = (np.argmax(y) + 1) * DT
    print(f"zeta={zeta}: overshoot {overshoot:.4f} (theory {expected:.4f}), peak at {t_peak:.3f} s")
    assert overshoot == pytest.approx(expected, abs=2e-3)
    assert t_peak == pytest.approx(math.pi / (15.0 * math.sqrt(1 - zeta**2)), abs=2 * DT)
    assert y[-1] == pytest.approx(0.01, rel=1e-6)


def test_default_steering_large_step_is_rate_limited_and_position_limited():
    params = PlantParams().steering
    y = _response(params, 2.0, 1.5)  # command beyond the end stop
    rate = np.diff(np.concatenate([[0.0], y])) / DT
    assert rate.max() <= params.rate_limit_per_s + 1e-9
    assert rate.max() == pytest.approx(params.rate_limit_per_s, rel=1e-6)  # the limit is active
    assert y.max() == pytest.approx(params.max_value)
    assert np.all(y <= params.max_value)


def test_dead_time_is_respected():
    params = PlantParams().accel
    y = _response(params, -5.0, 0.2)
    delay = round(params.dead_time_s / DT)
    assert np.all(y[:delay] == 0.0)
    assert y[delay] < 0.0


def test_accel_actuator_clips_commands_and_reset_settles():
    act = SecondOrderActuator(PlantParams().accel, DT)
    act.reset(-20.0)
    assert act.value == -11.0 and act.rate == 0.0
    for _ in range(3000):
        act.step(9.0)
    assert act.value == pytest.approx(4.0, abs=1e-6)


def test_actuator_params_validation_names_field():
    with pytest.raises(ValueError, match="damping_ratio"):
        ActuatorParams(natural_freq_radps=10.0, damping_ratio=-1.0, rate_limit_per_s=1.0, min_value=0.0,
                       max_value=1.0)
    with pytest.raises(ValueError, match="min_value"):
        ActuatorParams(natural_freq_radps=10.0, damping_ratio=1.0, rate_limit_per_s=1.0, min_value=1.0,
                       max_value=1.0)


# --------------------------------------------------------------------------------------------------------
MF = MagicFormula.from_params(TyreParams())
FZ0 = TyreParams().nominal_load_n


@pytest.mark.parametrize("mu", [1.0, 0.5, 0.3])
def test_pure_slip_peak_is_mu_fz_at_nominal_load(mu):
    alpha = np.linspace(-1.0, 1.0, 40001)
    _, fy = MF.forces(0.0, alpha, FZ0, mu)
    kappa = np.linspace(-1.0, 1.0, 40001)
    fx, _ = MF.forces(kappa, 0.0, FZ0, mu)
    assert np.abs(fy).max() / FZ0 == pytest.approx(mu, rel=1e-4)
    assert np.abs(fx).max() / FZ0 == pytest.approx(mu, rel=1e-4)
    assert kappa[np.argmax(fx)] == pytest.approx(MF.peak_slip(FZ0, mu), abs=1e-4)


def test_sign_conventions_and_symmetry_without_offsets():
    fx, fy = MF.forces_scalar(0.05, 0.05, FZ0, 1.0)
    assert fx > 0 and fy < 0  # driving slip pushes forward; positive slip angle pushes right
    for k, a in [(0.1, 0.05), (-0.3, 0.2), (0.02, 1.0)]:
        fxp, fyp = MF.forces_scalar(k, a, FZ0, 1.0)
        fxm, fym = MF.forces_scalar(k, -a, FZ0, 1.0)
        assert (fxm, fym) == pytest.approx((fxp, -fyp), rel=1e-12)
    assert MF.forces_scalar(0.0, 0.0, FZ0, 1.0) == (0.0, 0.0)
    with_offsets = MagicFormula.from_params(TyreParams(use_offsets=True))
    assert abs(with_offsets.forces_scalar(0.0, 0.0, FZ0, 1.0)[1]) > 10.0  # ply steer / conicity


def test_combined_slip_reduces_both_forces():
    fx0, _ = MF.forces_scalar(-0.1, 0.0, FZ0, 1.0)
    _, fy0 = MF.forces_scalar(0.0, 0.1, FZ0, 1.0)
    fx, fy = MF.forces_scalar(-0.1, 0.1, FZ0, 1.0)
    assert abs(fx) < abs(fx0) and abs(fy) < abs(fy0)


def test_tyre_is_finite_everywhere_and_zero_at_zero_load():
    rng = np.random.default_rng(0)
    kappa = np.concatenate([rng.normal(0, 10, 5000), [0.0, -1.0, 1e6, -1e6]])
    alpha = np.concatenate([rng.uniform(-1.6, 1.6, 5000), [0.0, math.pi / 2, -math.pi / 2, 0.0]])
    fz = np.concatenate([rng.uniform(-1000, 20000, 5000), [0.0, 0.0, 1.0, 3e4]])
    mu = rng.uniform(0.05, 1.5, fz.shape)
    fx, fy = MF.forces(kappa, alpha, fz, mu)
    assert np.all(np.isfinite(fx)) and np.all(np.isfinite(fy))
    lifted = fz <= 0
    assert np.all(fx[lifted] == 0) and np.all(fy[lifted] == 0)
    assert np.all(np.hypot(fx, fy) <= 1.15 * mu * np.maximum(fz, 0) + 1e-9)


def test_numpy_and_scalar_evaluators_agree():
    rng = np.random.default_rng(1)
    k, a, fz, mu = rng.normal(0, 0.3, 4), rng.uniform(-0.5, 0.5, 4), rng.uniform(0, 6000, 4), 0.7
    fx, fy = MF.forces(k, a, fz, mu)
    for i in range(4):
        assert MF.forces_scalar(k[i], a[i], fz[i], mu) == pytest.approx((fx[i], fy[i]), rel=1e-12, abs=1e-9)


def test_cornering_stiffness_is_degressive_in_load():
    def k_per_fz(fz):
        return -MF.forces_scalar(0.0, 1e-6, fz, 1.0)[1] / 1e-6 / fz

    assert k_per_fz(FZ0) == pytest.approx(21.92, rel=1e-4)  # [CR] p_ky1 at the nominal load
    assert k_per_fz(0.5 * FZ0) > k_per_fz(FZ0) > k_per_fz(2 * FZ0)


def test_params_validation_names_field_and_value():
    with pytest.raises(ValueError, match=r"ChassisParams.mass_kg = -1.0"):
        ChassisParams(mass_kg=-1.0)
    with pytest.raises(ValueError, match="brake_split_front"):
        ChassisParams(brake_split_front=1.5)
    with pytest.raises(ValueError, match="p_ky1"):
        TyreParams(p_ky1=21.92)
    with pytest.raises(ValueError, match="dt_s"):
        PlantParams(dt_s=0.02)
    with pytest.raises(ValueError, match="no field"):
        ChassisParams().replace(mass=1.0)
    assert ChassisParams().replace(mass_kg=1500).mass_kg == 1500.0
