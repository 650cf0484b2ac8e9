"""Drive-off after a stop: at standstill with a braking demand and the way clear, the prior mode's mean
releases the brake (`_SamplingController.prior`), for the baseline and MMPPI alike; before an obstacle on
the path it holds the brake."""

import numpy as np
import pytest

from mmppi.controller import MPPI, MultiModalMPPI
from mmppi.settings import MPPISettings
from model.vehicle import NX, Input, State

SETTINGS = MPPISettings(samples=512, seed=1)
IN_LANE_AHEAD = np.array([[6.0, 0.0, 0.0, 0.0, 0.99]])
OTHER_LANE_AHEAD = np.array([[6.0, 3.5, 0.0, 0.0, 0.99]])


def stopped(ax_mps2=-8.0, vx_mps=0.0):
    x = np.zeros(NX)
    x[State.AX], x[State.VX] = ax_mps2, vx_mps
    return x


@pytest.mark.parametrize("cls", [MPPI, MultiModalMPPI])
@pytest.mark.parametrize("obstacles", [(), OTHER_LANE_AHEAD])
def test_a_stopped_car_with_the_way_clear_releases_the_brake_and_plans_to_drive_off(cls, obstacles):
    ctl = cls(SETTINGS, v_ref_mps=20.0)
    prior = ctl.prior(stopped(), np.asarray(obstacles, float).reshape(-1, 5))
    assert prior[0, Input.JERK] == pytest.approx(ctl.limits.max_jerk_mps3)
    assert np.all(prior[:, Input.JERK] >= 0) and prior[:, Input.JERK].sum() * 0.05 == pytest.approx(8.0)
    plan = ctl.step(stopped(), obstacles)
    assert not plan.fallback and plan.x_plan[-1, State.VX] > 1.0, plan.x_plan[-1, State.VX]


@pytest.mark.parametrize("cls", [MPPI, MultiModalMPPI])
def test_an_obstacle_on_the_path_beyond_the_horizons_reach_does_not_hold_the_brake(cls):
    ctl = cls(SETTINGS, v_ref_mps=20.0)  # the horizon covers 2.5 s x 20 m/s = 50 m (+ a body length)
    far = np.array([[400.0, 0.0, 0.0, 0.0, 0.99]])  # a parked car far down the road
    assert ctl.prior(stopped(), far)[0, Input.JERK] == pytest.approx(ctl.limits.max_jerk_mps3)
    within = np.array([[45.0, 0.0, 0.0, 0.0, 0.99]])
    np.testing.assert_array_equal(ctl.prior(stopped(), within), np.zeros((50, 2)))
    # the step's reference-speed override sets the reach: at 10 m/s, 45 m is out of it
    assert ctl.prior(stopped(), within, v_ref_mps=10.0)[0, Input.JERK] > 0


@pytest.mark.parametrize("cls", [MPPI, MultiModalMPPI])
def test_before_an_obstacle_on_the_path_the_brake_is_held(cls):
    ctl = cls(SETTINGS, v_ref_mps=20.0)
    np.testing.assert_array_equal(ctl.prior(stopped(), IN_LANE_AHEAD), np.zeros((50, 2)))
    plan = ctl.step(stopped(), IN_LANE_AHEAD)
    assert plan.x_plan[-1, State.VX] < 0.5


def test_a_moving_or_unbraked_car_keeps_the_shifted_plan():
    ctl = MPPI(SETTINGS, v_ref_mps=20.0)
    ctl.u_last = np.tile([0.01, -3.0], (50, 1))
    for x in (stopped(vx_mps=2.0), stopped(ax_mps2=0.5)):
        np.testing.assert_array_equal(ctl.prior(x), ctl.u_last)
