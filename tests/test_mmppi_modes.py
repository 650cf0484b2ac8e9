"""Mode activation (TCPA) and the mean sequences of the braking, acceleration and evasive modes."""

import numpy as np
import pytest
from conftest import ego_state

from mmppi.evasive import evasive_mode, plan_swerve
from mmppi.modes import (
    acceleration_limit_mps2,
    braking_limit_mps2,
    jerk_to,
    longitudinal_mode,
    most_critical,
    most_critical_rows,
    tcpa_dcpa,
)
from model import Limits, ReferencePath, VehicleParams, build_step
from model.cost import TERMS
from model.vehicle import Input, State

VEH, LIM = VehicleParams(), Limits()


def ego(vx=20.0, **kw):
    return ego_state(vx, **kw)


def test_tcpa_head_on_crossing_receding_static():
    x = ego(20.0)
    obs = np.array(
        [
            [100.0, 0.0, -20.0, 0.0, 1.0],  # head-on: closing at 40 m/s -> 2.5 s, dcpa 0
            [40.0, -20.0, 0.0, 10.0, 1.0],  # crossing: both reach (40, 0) at t = 2 s
            [-30.0, 0.0, -5.0, 0.0, 1.0],  # behind and receding -> 0
            [60.0, 3.0, 0.0, 0.0, 1.0],  # static, 3 m beside the lane: t = 3 s, dcpa 3
        ]
    )
    t, d = tcpa_dcpa(x, obs)
    np.testing.assert_allclose(t, [2.5, 2.0, 0.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(d, [0.0, 0.0, 30.0, 3.0], atol=1e-12)


def test_modes_activate_on_tcpa_alone_and_optionally_on_dcpa():
    x = ego(25.0)
    assert most_critical(x, np.zeros((0, 5)), VEH, LIM, 2.0) is None
    near = most_critical(x, [[45.0, 0.0, 0.0, 0.0, 1.0]], VEH, LIM, 2.0)  # 1.8 s ahead, in lane
    assert near.critical and near.tcpa_s == pytest.approx(1.8)
    far = most_critical(x, [[75.0, 0.0, 0.0, 0.0, 1.0]], VEH, LIM, 2.0)  # 3 s ahead
    assert not far.critical
    beside = [[45.0, 8.0, 0.0, 0.0, 1.0]]  # passes 8 m beside: TCPA 1.8 s is enough (the paper's rule)
    assert most_critical(x, beside, VEH, LIM, 2.0).critical
    assert not most_critical(x, beside, VEH, LIM, 2.0, dcpa_gate=True).critical
    behind = most_critical(x, [[-10.0, 0.0, 0.0, 0.0, 1.0]], VEH, LIM, 2.0)  # receding: never critical
    assert not behind.critical
    # the possible collision wins over a nearer harmless one
    both = most_critical(x, [[20.0, 8.0, 0.0, 0.0, 1.0], [45.0, 0.0, 0.0, 0.0, 1.0]], VEH, LIM, 2.0)
    assert both.index == 1 and both.critical


def test_most_critical_rows():
    x = ego(20.0)
    obs = np.array([[200.0, 0, 0, 0, 1], [30.0, 0, 0, 0, 1], [30.0, 10, 0, 0, 1], [50.0, 0, 0, 0, 1]])
    assert most_critical_rows(x, obs, 2).tolist() == [1, 3]  # the two ahead on course, in given order
    assert most_critical_rows(x, obs, 9).tolist() == [0, 1, 2, 3]


def _terms_along(u, x0, mu=1.0, steps=50):
    """Unweighted cost terms along the prediction of u from x0 (CasADi reference)."""
    sm = build_step()
    p = sm.default_p(vehicle=VehicleParams(mu=mu), v_ref_mps=x0[State.VX])
    x, rows = x0.copy(), []
    for k in range(steps):
        x, _ = sm(x, u[k], k, p)
        rows.append(np.asarray(sm.terms(x, u[k], k, p)).ravel())
    return np.array(rows), x


@pytest.mark.parametrize("mu", [1.0, 0.5, 0.3])
def test_brake_and_accel_means_respect_limits_and_friction(mu):
    veh = VehicleParams(mu=mu)
    targets = [(braking_limit_mps2(veh, LIM), "brake"), (acceleration_limit_mps2(veh, LIM), "accel")]
    for target, kind in targets:
        x0 = ego(20.0, ax=0.5)
        u = longitudinal_mode(x0, target, 50, 0.05, LIM)
        assert np.all(u[:, Input.DELTA_RATE] == 0)
        assert np.all(np.abs(u[:, Input.JERK]) <= LIM.max_jerk_mps3 + 1e-12)
        ax = x0[State.AX] + np.cumsum(u[:, Input.JERK]) * 0.05
        assert ax[-1] == pytest.approx(target) and LIM.min_accel_mps2 <= target <= LIM.max_accel_mps2
        rows, _ = _terms_along(u, x0, mu)
        friction = rows[:, TERMS.index("friction_limit")]
        assert friction.sum() == 0, f"{kind} mode on mu={mu} breaks the friction margin"
    assert braking_limit_mps2(VehicleParams(mu=1.0), LIM) == LIM.min_accel_mps2  # actuator-limited on dry


def test_swerve_side_and_shape():
    path = ReferencePath.straight(left_edge_m=5.25, right_edge_m=-1.75)
    x = ego(25.0)
    # obstacle in the right lane: plenty of room on the left
    s = plan_swerve(x, np.array([40.0, 0.0, 0.0, 0.0, 1.0]), path, VEH, LIM)
    assert s.lateral_shift_m > 2.5 and s.longitudinal_accel_mps2 < 0
    # obstacle in the left lane with the ego there: swerve right
    s = plan_swerve(ego(25.0, y=3.5), np.array([40.0, 3.5, 0.0, 0.0, 1.0]), path, VEH, LIM)
    assert s.lateral_shift_m < -2.0
    a_total = LIM.friction_safety * VEH.mu * 9.81
    assert s.lateral_accel_mps2 == pytest.approx(0.8 * a_total)
    # braking: the friction circle's remainder at most, and no more than both axles bear while cornering
    assert np.hypot(s.lateral_accel_mps2, s.longitudinal_accel_mps2) <= a_total + 1e-9
    assert s.longitudinal_accel_mps2 == pytest.approx(braking_limit_mps2(VEH, LIM, s.lateral_accel_mps2))
    # cornering: the unloaded rear axle bears less braking
    assert braking_limit_mps2(VEH, LIM, s.lateral_accel_mps2) > braking_limit_mps2(VEH, LIM)


def test_the_swerve_clears_every_row_that_blocks_beside_the_critical_one():
    # a box across the lane as three circles (y = -0.5, 1.0, 2.5): around the middle one alone the swerve
    # would aim into the box; the rows beside it widen the band it clears. A row far ahead does not.
    path = ReferencePath.straight(left_edge_m=8.75, right_edge_m=-8.75)
    x, r = ego(25.0), 1.17
    rows = np.array([[40.0, y, 0.0, 0.0, r] for y in (-0.5, 1.0, 2.5)])
    reach = r + VEH.ego_radius_m + LIM.safe_dist_obstacle_m
    alone = plan_swerve(x, rows[1], path, VEH, LIM)
    assert -0.5 - reach < alone.lateral_shift_m < 2.5 + reach  # inside the band of the whole box
    s = plan_swerve(x, rows[1], path, VEH, LIM, others=rows[[0, 2]])
    assert s.lateral_shift_m >= 2.5 + reach - 1e-9 or s.lateral_shift_m <= -0.5 - reach + 1e-9
    far = np.array([[80.0, 2.5, 0.0, 0.0, r]])
    assert plan_swerve(x, rows[1], path, VEH, LIM, others=far).lateral_shift_m == alone.lateral_shift_m


def test_evasive_mean_within_limits_and_moves_sideways():
    path = ReferencePath.straight()
    x0 = ego(25.0)
    u, swerve = evasive_mode(x0, np.array([45.0, 0.0, 0.0, 0.0, 1.0]), path, VEH, LIM, 50, 0.05)
    assert np.all(np.abs(u[:, Input.DELTA_RATE]) <= LIM.max_steer_rate_radps + 1e-12)
    assert np.all(np.abs(u[:, Input.JERK]) <= LIM.max_jerk_mps3 + 1e-12)
    delta = np.cumsum(u[:, Input.DELTA_RATE]) * 0.05
    assert np.abs(delta).max() <= LIM.max_steer_rad
    rows, x_end = _terms_along(u, x0)
    assert x_end[State.Y] > 2.0  # it did move to the left lane
    assert rows[:, TERMS.index("sideslip_limit")].sum() <= 2  # and stayed (almost) stable


def test_jerk_to_reaches_the_target_as_fast_as_allowed():
    for ax0, target in [(0.0, -9.0), (0.5, 3.0), (-2.0, -2.0), (1.0, 0.9)]:
        j = jerk_to(ax0, target, 50, 0.05, 25.0)
        ax = ax0 + np.cumsum(j) * 0.05
        assert np.all(np.abs(j) <= 25.0 + 1e-12) and ax[-1] == pytest.approx(target)
        first = int(np.argmax(np.isclose(ax, target))) if ax0 != target else 0
        assert first == int(np.ceil(abs(target - ax0) / (25.0 * 0.05) - 1e-9)) - (1 if ax0 != target else 0)
