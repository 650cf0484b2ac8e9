"""The brake mode's relief from the slow-side penalties applies only while an obstacle lies on the reference
path ahead (`MPPISettings.brake_relief = "blocking"`, `mmppi.modes.blocks_path`; docs/model.md)."""

import numpy as np
import pytest

from mmppi.controller import MultiModalMPPI, brake_plain_weights, default_mode_weights
from mmppi.modes import blocks_path
from mmppi.settings import MPPISettings
from model import CostWeights, ReferencePath, VehicleParams
from model.vehicle import NX, State

SETTINGS = MPPISettings(samples=1024, seed=3)
V_REF_MPS = 27.8
OTHER_LANE = np.array([[30.0, 3.5, 0.0, 0.0, 0.99]])  # 1.7 s ahead at 17.5 m/s, in the left lane
OWN_LANE = np.array([[30.0, 0.0, 0.0, 0.0, 0.99]])


def ego(vx=17.5, **kw):
    x = np.zeros(NX)
    x[State.VX] = vx
    for name, value in kw.items():
        x[State[name.upper()]] = value
    return x


def test_blocks_path_on_a_straight_road():
    path, veh = ReferencePath.straight(), VehicleParams()
    rows = np.array([
        [30.0, 0.0, 0.0, 0.0, 0.99],   # in the lane ahead
        [30.0, 3.5, 0.0, 0.0, 0.99],   # in the other lane: 3.5 m > 0.805 + 0.99 + 0.5
        [30.0, 2.2, 0.0, 0.0, 0.99],   # half into the lane
        [-10.0, 0.0, 0.0, 0.0, 0.99],  # behind the car
        [30.0, -12.0, 0.0, 7.0, 0.5],  # crossing: 12 m to the right now, on the path at its closest approach
        [30.0, -12.0, 0.0, -7.0, 0.5],  # the same, moving away from the road
        [30.0, -14.0, 0.0, 6.0, 0.5],  # crossing 2.3 s from now, within the 2.5 s horizon (not at its CPA)
        [30.0, -20.0, 0.0, 6.0, 0.5],  # crossing 3.3 s from now, after the horizon
    ])
    assert blocks_path(ego(17.5), rows, path, veh).tolist() == [True, False, True, False, True, False, True,
                                                                 False]
    assert blocks_path(ego(17.5), np.zeros((0, 5)), path, veh).shape == (0,)


def test_blocks_path_is_judged_on_the_path_not_on_the_cars_lane():
    # the car is in the left lane (after a first evasion); the obstacle ahead of it in that lane is beside the
    # path, so stopping is not the brake mode's purpose: the nominal cost steers the car back to the path
    path, veh = ReferencePath.straight(), VehicleParams()
    assert not blocks_path(ego(17.5, y=3.5), OTHER_LANE, path, veh)[0]


def test_plain_brake_weights_keep_the_slow_side_penalties():
    nominal = CostWeights()
    plain, relief = brake_plain_weights(nominal), default_mode_weights(nominal)["brake"]
    assert plain.velocity_slow == nominal.velocity_slow and plain.low_speed == nominal.low_speed
    assert plain.jerk == 0 and relief.velocity_slow == 0 and relief.low_speed == 0


def _brake_row(ctl):
    row = np.asarray(ctl.ws.p_rows[ctl.ws.modes.index("brake"), ctl.ws._w], dtype=float)
    return dict(zip(CostWeights.field_names(), row, strict=True))


def test_the_brake_row_follows_the_relief_and_reset_restores_it():
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=V_REF_MPS)
    plan = ctl.step(ego(), OTHER_LANE)
    assert plan.modes_active_reason == "tcpa" and not plan.brake_relief
    assert _brake_row(ctl)["velocity_slow"] == pytest.approx(CostWeights().velocity_slow)
    plan = ctl.step(ego(), OWN_LANE)
    assert plan.brake_relief and _brake_row(ctl)["velocity_slow"] == 0
    ctl.step(ego(), OTHER_LANE)
    ctl.reset()
    assert _brake_row(ctl)["velocity_slow"] == 0  # back to the workspace's starting variant


@pytest.mark.parametrize("relief, brake_wins", [("always", True), ("blocking", False)])
def test_below_the_reference_speed_the_brake_mode_wins_only_with_an_excuse(relief, brake_wins):
    # the defect the rule removes: below the reference speed, with the relief the brake mode's samples are
    # the cheapest whatever the obstacle, so the car stopped before an obstacle in the other lane
    ctl = MultiModalMPPI(SETTINGS.replace(brake_relief=relief), v_ref_mps=V_REF_MPS)
    plan = ctl.step(ego(), OTHER_LANE)
    assert (plan.share("brake") > 0.5) == brake_wins, [(m.name, m.weight) for m in plan.modes]
    assert plan.brake_relief == (relief == "always")


def test_an_obstacle_in_the_lane_keeps_the_relief():
    plan = MultiModalMPPI(SETTINGS, v_ref_mps=V_REF_MPS).step(ego(), OWN_LANE)
    assert plan.brake_relief and plan.share("brake") > 0.5


def test_brake_relief_setting_is_checked():
    with pytest.raises(ValueError, match="brake_relief"):
        MPPISettings(brake_relief="sometimes")
