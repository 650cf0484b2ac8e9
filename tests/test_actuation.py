"""From plans to actuator commands (`scenarios.actuation`): the lead is the actuator's mean delay, the
lead command delivers the plan on time where integration lags it, and bad input fails loudly."""

import numpy as np
import pytest

from model.params import Limits
from model.vehicle import Input
from scenarios.actuation import Actuation, equivalent_delay_s, integrated_input
from scenarios.actuators import SecondOrderActuator
from scenarios.plant_params import PlantParams

DT_CTRL_S, DT_PLANT_S = 0.05, 1e-3


def test_integrated_input_of_a_zero_order_hold_sequence():
    u = np.array([1.0, -2.0, 4.0])
    assert integrated_input(u, 0.05, 0.0) == 0.0
    assert integrated_input(u, 0.05, 0.025) == pytest.approx(0.025)
    assert integrated_input(u, 0.05, 0.075) == pytest.approx(0.05 - 0.05)
    assert integrated_input(u, 0.05, 0.15) == pytest.approx(0.05 * (1 - 2 + 4))
    # beyond the horizon the last value is held
    assert integrated_input(u, 0.05, 0.25) == pytest.approx(0.05 * 3 + 0.1 * 4)


@pytest.mark.parametrize("which", ["steering", "accel"])
def test_equivalent_delay_is_the_mean_delay_of_the_step_response(which):
    params = getattr(PlantParams(), which)
    act = SecondOrderActuator(params, DT_PLANT_S)
    step = 0.2 * params.rate_limit_per_s * 0.01  # small: the rate limit stays inactive
    act.reset(0.0)
    y = np.array([act.step(step) for _ in range(3000)]) / step
    mean_delay_s = float(np.sum(1.0 - y) * DT_PLANT_S)  # integral of (1 - y(t)): the first moment
    assert mean_delay_s == pytest.approx(equivalent_delay_s(params), abs=2e-3)


def _deliver(kind: str, jerk_mps3: float, ramp_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Fly one plan (a braking ramp, then held) through the plant's brake actuator for 1 s; returns the
    planned and the delivered acceleration at 1 kHz."""
    params = PlantParams()
    act = SecondOrderActuator(params.accel, DT_PLANT_S)
    inter = Actuation(kind, params, Limits(), DT_CTRL_S)
    u_plan = np.zeros((50, 2))
    u_plan[:round(ramp_s / DT_CTRL_S), Input.JERK] = jerk_mps3
    planned, delivered = [], []
    for k in range(round(1.0 / DT_PLANT_S)):
        i, j = divmod(k, round(DT_CTRL_S / DT_PLANT_S))
        if j == 0 and (kind == "integrate" or i == 0):  # integrate: the rates of the plan's current step
            inter.apply(i * DT_CTRL_S, u_plan[i], u_plan[i:], 0.0, act.value)
        _, ax_cmd = inter.command(k * DT_PLANT_S, DT_PLANT_S)
        planned.append(jerk_mps3 * min((k + 1) * DT_PLANT_S, ramp_s))
        delivered.append(act.step(ax_cmd))
    return np.array(planned), np.array(delivered)


def test_lead_delivers_the_planned_braking_on_time_where_integration_lags():
    errors = {}
    for kind in ("integrate", "lead"):
        planned, delivered = _deliver(kind, jerk_mps3=-30.0, ramp_s=0.3)
        errors[kind] = float(np.sqrt(np.mean((planned - delivered) ** 2)))
    # measured: RMS 2.31 m/s^2 integrating (the ramp arrives ~0.17 s late), 0.68 m/s^2 with the lead (what
    # is left is the second-order shape, which a pure lead does not invert)
    assert errors["lead"] < 0.4 * errors["integrate"], errors
    assert errors["lead"] < 1.0, errors


def test_integrate_holds_the_applied_rates_and_clips_to_the_limits():
    lim = Limits()
    inter = Actuation("integrate", PlantParams(), lim, DT_CTRL_S)
    assert inter.lead_s == (0.0, 0.0)
    inter.apply(0.0, np.array([0.2, -5.0]), np.zeros((50, 2)), 0.3, -1.0)
    for k in range(50):
        steer, ax = inter.command(k * DT_PLANT_S, DT_PLANT_S)
    assert steer == pytest.approx(0.2 * 0.05) and ax == pytest.approx(-5.0 * 0.05)
    assert inter.estimate(0.3, -1.0) == (steer, ax)  # its own integrators, not the measurements
    inter.apply(0.05, np.array([0.0, -1e4]), np.zeros((50, 2)), 0.0, 0.0)
    assert inter.command(0.05, 0.01)[1] == lim.min_accel_mps2


def test_lead_starts_from_the_measured_outputs():
    inter = Actuation("lead", PlantParams(), Limits(), DT_CTRL_S)
    assert inter.lead_s == pytest.approx((0.01 + 2 * 0.8 / 15.0, 0.02 + 2 * 0.9 / 12.0))
    assert inter.estimate(0.05, -3.0) == (0.05, -3.0)
    u_plan = np.zeros((50, 2))
    u_plan[:, Input.JERK] = -10.0
    inter.apply(1.0, u_plan[0], u_plan, 0.05, -3.0)
    steer, ax = inter.command(1.0, DT_PLANT_S)
    assert steer == pytest.approx(0.05)
    assert ax == pytest.approx(-3.0 - 10.0 * (DT_PLANT_S + inter.lead_s[1]))


def test_bad_actuation_and_non_finite_commands_fail():
    with pytest.raises(ValueError, match="actuation must be one of integrate, lead"):
        Actuation("leed", PlantParams(), Limits(), DT_CTRL_S)
    inter = Actuation("lead", PlantParams(), Limits(), DT_CTRL_S)
    inter.apply(0.0, np.zeros(2), np.full((50, 2), np.nan), 0.0, 0.0)
    with pytest.raises(FloatingPointError):
        inter.command(0.0, DT_PLANT_S)
