"""Single-track model against independent vehicle-dynamics facts (not the same formulas again)."""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from model import VehicleParams, build_step
from model.params import GRAVITY_MPS2
from model.tyre import fiala_lateral_force, max_lateral_force
from model.vehicle import NX, State, dynamics, dynamics_function, rk2_step


def _simulate(x0, veh, seconds, dt=0.01, u=(0.0, 0.0)):
    x, uu = ca.SX.sym("x", NX), ca.SX.sym("u", 2)
    step = ca.Function("s", [x, uu], [rk2_step(x, uu, dt, veh)])
    xs = [np.asarray(x0, float)]
    for _ in range(int(round(seconds / dt))):
        xs.append(np.asarray(step(xs[-1], u)).ravel())
    return np.array(xs)


def _state(**kw):
    x = np.zeros(NX)
    for name, value in kw.items():
        x[State[name.upper()]] = value
    return x


@pytest.mark.parametrize("c_rear", [None, 160_000.0])  # default (neutral) and a clear understeerer
def test_linear_steady_cornering_yaw_rate(c_rear):
    veh = VehicleParams(drag_coeff_kgpm=0.0)
    if c_rear:
        veh = veh.replace(cornering_stiffness_rear_npr=c_rear)
    delta = 0.004
    xs = _simulate(_state(vx=20.0, delta=delta), veh, seconds=4.0)
    x_end = xs[-1]
    v, L = x_end[State.VX], veh.wheelbase_m
    k_us = (
        veh.mass_kg
        * (veh.lr_m / veh.cornering_stiffness_front_npr - veh.lf_m / veh.cornering_stiffness_rear_npr)
        / L
    )
    r_expected = v * delta / (L + k_us * v**2)
    assert abs(xs[-1, State.R] - xs[-50, State.R]) < 1e-4 * abs(r_expected)  # steady
    assert x_end[State.R] == pytest.approx(r_expected, rel=0.02)
    if c_rear:
        assert k_us > 1e-3 and x_end[State.R] < v * delta / L  # understeer: less yaw than kinematic


def test_ramp_steer_lateral_acceleration_bounded_by_friction():
    veh = VehicleParams(mu=0.9)
    f = dynamics_function(veh)
    x, uu = ca.SX.sym("x", NX), ca.SX.sym("u", 2)
    step = ca.Function("s", [x, uu], [rk2_step(x, uu, 0.005, veh)])
    state, max_ay = _state(vx=20.0), 0.0
    for _ in range(int(4.0 / 0.005)):  # steer ramp at 0.1 rad/s up to 0.4 rad
        xdot = np.asarray(f(state, [0.1, 0.0])).ravel()
        ay = xdot[State.VY] + state[State.VX] * state[State.R]
        max_ay = max(max_ay, abs(ay))
        state = np.asarray(step(state, [0.1, 0.0])).ravel()
        assert np.all(np.isfinite(state))
    assert max_ay <= veh.mu * GRAVITY_MPS2 * 1.03
    assert max_ay >= 0.8 * veh.mu * GRAVITY_MPS2  # it did reach the limit


def test_straight_line_acceleration_is_ax_minus_drag():
    veh = VehicleParams()
    f = dynamics_function(veh)
    for vx, ax in [(10.0, 2.0), (25.0, -6.0), (30.0, 0.0)]:
        xdot = np.asarray(f(_state(vx=vx, ax=ax), [0.0, 0.0])).ravel()
        assert xdot[State.VX] == pytest.approx(ax - veh.drag_coeff_kgpm * vx**2 / veh.mass_kg, rel=1e-9)
        assert xdot[State.X] == pytest.approx(vx) and xdot[State.THETA] == pytest.approx(vx, rel=1e-6)
        assert xdot[State.VY] == pytest.approx(0.0, abs=1e-12)


def test_friction_circle_leaves_no_lateral_force_and_no_nan():
    mu, fz, c = 1.0, 5000.0, 120_000.0
    for fx in (mu * fz, 1.5 * mu * fz, -3 * mu * fz):
        fy_max = float(ca.evalf(max_lateral_force(mu, fz, fx)))
        assert 0 < fy_max < 0.01 * mu * fz
        fy = float(ca.evalf(fiala_lateral_force(0.1, c, fy_max)))
        assert np.isfinite(fy) and abs(fy) < 0.01 * mu * fz
    assert float(ca.evalf(max_lateral_force(mu, fz, 0.0))) == pytest.approx(mu * fz, rel=1e-4)
    # the derated curve saturates at the derated maximum
    fy_max = float(ca.evalf(max_lateral_force(mu, fz, 0.6 * mu * fz)))
    assert float(ca.evalf(fiala_lateral_force(0.5, c, fy_max))) == pytest.approx(-fy_max)


def test_braking_comes_to_rest_instead_of_reversing():
    xs = _simulate(_state(vx=5.0, ax=-8.0), VehicleParams(), seconds=3.0)
    assert xs[-1, State.VX] == pytest.approx(0.0, abs=0.05)
    assert xs[:, State.VX].min() > -0.05


@pytest.mark.parametrize("vx", [0.0, -3.0, 1e-9])
def test_standstill_and_reversing_have_finite_derivatives(vx):
    x, u = ca.SX.sym("x", NX), ca.SX.sym("u", 2)
    veh = VehicleParams()
    f = ca.Function("f", [x, u], [dynamics(x, u, veh), ca.jacobian(dynamics(x, u, veh), ca.vertcat(x, u))])
    for vy, r, delta, ax in [(0, 0, 0, 0), (0.5, 0.3, 0.4, -9.0), (-1.0, -1.0, -0.5, 3.0)]:
        val, jac = f(_state(vx=vx, vy=vy, r=r, delta=delta, ax=ax), [0.3, -5.0])
        assert np.all(np.isfinite(np.asarray(val))) and np.all(np.isfinite(np.asarray(jac)))


_step = build_step(n_obstacles=2)
_p = _step.default_p(obstacles=[[30.0, 0.5, -5.0, 0.0, 1.0], [60.0, 3.0, 0.0, 1.0, 0.5]])


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-50, 50), min_size=2, max_size=2),  # X, Y
    st.floats(-7, 7),
    st.floats(-5, 60),
    st.floats(-15, 15),
    st.floats(-3, 3),  # psi vx vy r
    st.floats(0, 500),
    st.floats(-1.2, 1.2),
    st.floats(-15, 8),  # theta delta ax
    st.floats(-5, 5),
    st.floats(-60, 60),
    st.integers(0, 49),  # inputs, step index
)
def test_random_states_never_nan(xy, psi, vx, vy, r, theta, delta, ax, ddelta, jerk, k):
    x = np.array([xy[0], xy[1], psi, vx, vy, r, theta, delta, ax])
    x_next, cost = _step(x, np.array([ddelta, jerk]), k, _p)
    assert np.all(np.isfinite(x_next)) and np.isfinite(cost) and cost >= 0


def test_fiala_from_slope_equals_the_angle_form():
    """The atan-free evaluation used by the model is the textbook Fiala curve of alpha = atan(z) - d."""
    from model.tyre import fiala_from_slope

    z, d, c, f = (ca.SX.sym(n) for n in "zdcf")
    fast = ca.Function("fast", [z, d, c, f], [fiala_from_slope(z, d, c, f)])
    ref = ca.Function("ref", [z, d, c, f], [fiala_lateral_force(ca.atan(z) - d, c, f)])
    rng = np.random.default_rng(0)
    zs = np.concatenate([rng.normal(0, 0.1, 3000), rng.normal(0, 5, 1000)])
    ds = rng.uniform(-1.2, 1.2, zs.size)  # includes |alpha| > pi/2 (sliding while reversing)
    cs, fs = rng.uniform(5e4, 2e5, zs.size), rng.uniform(50, 8000, zs.size)
    got, want = np.asarray(fast(zs, ds, cs, fs)).ravel(), np.asarray(ref(zs, ds, cs, fs)).ravel()
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-6 * fs.max())


def test_a_car_at_rest_with_steered_wheels_stays_at_rest():
    # the floored slip angles alone gave a front force C_f d that nothing balanced at rest: the predicted car
    # turned 111 deg in 2.5 s (d = 0.3, brakes on) and slid forever at d = 0.05
    veh = VehicleParams()
    for delta in (0.05, 0.3, -0.5):
        x = _simulate(_state(delta=delta, ax=-8.0), veh, seconds=2.5, dt=0.05)[-1]
        assert abs(x[State.PSI]) < 1e-9 and np.hypot(x[State.X], x[State.Y]) < 1e-9, (delta, x)
    braked = _simulate(_state(vx=10.0, delta=0.05, ax=-6.0), veh, seconds=5.0, dt=0.05)
    assert abs(braked[-1, State.VX]) < 1e-3 and abs(braked[-1, State.R]) < 1e-3  # stops turning with it
    assert abs(braked[-1, State.PSI] - braked[-20, State.PSI]) < 1e-3


def test_low_speed_yaw_rate_is_near_the_kinematic_bicycle():
    veh = VehicleParams()
    v, delta = 3.0, 0.1
    r = _simulate(_state(vx=v, delta=delta), veh, seconds=2.0, dt=0.05)[-1, State.R]
    kinematic = v * np.tan(delta) / veh.wheelbase_m
    assert 0.9 * kinematic < r < 1.6 * kinematic  # the floored slip angles alone: 2.25x


def test_the_tyre_sees_the_steer_angle_clamped_so_the_front_force_never_flips():
    veh = VehicleParams()
    f = dynamics_function(veh)
    below, above = (float(f(_state(vx=5.0, delta=d), [0.0, 0.0])[State.VX]) for d in (1.5, 1.7))
    assert below < 0 and above < 0 and abs(above - below) < 1e-9  # was -5.6 then +5.3 m/s^2 at pi/2


def test_a_slow_car_sliding_sideways_decelerates_no_faster_than_friction_allows():
    # the kinematic blend keyed on vx relaxed a sideways slide (vx = 2, vy = -5.5 m/s) at 4 g
    from model.vehicle import KINEMATIC_RELAX_S, stable_slip_speed_floor

    for mu in (1.0, 0.4):
        veh = VehicleParams(mu=mu)
        x, u = ca.SX.sym("x", NX), ca.SX.sym("u", 2)
        floor = float(stable_slip_speed_floor(veh, 0.05))
        f = ca.Function("f", [x, u], [dynamics(x, u, veh, floor, KINEMATIC_RELAX_S)])
        for vx, vy in ((2.0, -5.5), (0.5, 1.5), (0.0, -0.8)):
            ay = float(f(_state(vx=vx, vy=vy), [0.0, 0.0])[State.VY])
            assert abs(ay) <= 1.05 * mu * GRAVITY_MPS2, (mu, vx, vy, ay)
