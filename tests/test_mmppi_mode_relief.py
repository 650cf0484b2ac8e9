"""The extra modes' cost variants (the brake mode's relief from the slow-side penalties, ...) apply only while
an obstacle lies on the reference path (`MPPISettings.mode_relief = "blocking"`, `mmppi.modes.blocks_path`;
docs/model.md)."""

import numpy as np
import pytest
from conftest import ego_state

from mmppi.controller import (
    RELIEVED_MODES,
    SAFETY_TERMS,
    MultiModalMPPI,
    default_mode_weights,
    plain_mode_weights,
)
from mmppi.modes import blocks_path
from mmppi.settings import MPPISettings
from model import CostWeights, ReferencePath, VehicleParams

SETTINGS = MPPISettings(samples=1024, seed=3)
V_REF_MPS = 27.8
OTHER_LANE = np.array([[30.0, 3.5, 0.0, 0.0, 0.99]])  # 1.7 s ahead at 17.5 m/s, in the left lane
OWN_LANE = np.array([[30.0, 0.0, 0.0, 0.0, 0.99]])


def ego(vx=17.5, **kw):
    return ego_state(vx, **kw)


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


def test_plain_weights_are_the_nominal_cost_the_brake_modes_without_the_jerk_term():
    nominal = CostWeights()
    plain, variants = plain_mode_weights(nominal), default_mode_weights(nominal)
    assert plain["brake"] == nominal.replace(jerk=0.0)
    assert plain["accel"] == nominal and plain["evasive"] == nominal and plain["prior"] == nominal
    assert variants["brake"].velocity_slow == 0 and variants["evasive"].velocity_slow == 0
    for m in RELIEVED_MODES:
        assert all(getattr(plain[m], t) == getattr(variants[m], t) for t in SAFETY_TERMS)


def _row(ctl, mode):
    row = np.asarray(ctl.ws.p_rows[ctl.ws.modes.index(mode), ctl.ws._w], dtype=float)
    return dict(zip(CostWeights.field_names(), row, strict=True))


def test_the_mode_rows_follow_the_relief_and_reset_restores_them():
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=V_REF_MPS)
    nominal = CostWeights()
    plan = ctl.step(ego(), OTHER_LANE)
    assert plan.modes_active_reason == "tcpa" and not plan.mode_relief
    for m in ("brake", "evasive"):
        assert _row(ctl, m)["velocity_slow"] == pytest.approx(nominal.velocity_slow)
    assert _row(ctl, "accel")["velocity_fast"] == pytest.approx(nominal.velocity_fast)
    plan = ctl.step(ego(), OWN_LANE)
    assert plan.mode_relief and _row(ctl, "brake")["velocity_slow"] == 0
    assert _row(ctl, "accel")["velocity_fast"] == 0
    ctl.step(ego(), OTHER_LANE)
    ctl.reset()
    assert _row(ctl, "evasive")["velocity_slow"] == 0  # back to the workspace's starting variants


@pytest.mark.parametrize("relief, extra_modes_win", [("always", True), ("blocking", False)])
def test_below_the_reference_speed_braking_and_swerving_win_only_with_an_excuse(relief, extra_modes_win):
    # the defect the rule removes: below the reference speed, with their variants the brake and evasive
    # modes' samples are the cheapest whatever the obstacle, so the car stopped (or swerved) before an
    # obstacle in the other lane
    ctl = MultiModalMPPI(SETTINGS.replace(mode_relief=relief), v_ref_mps=V_REF_MPS)
    plan = ctl.step(ego(), OTHER_LANE)
    # (accelerating may win under the nominal cost: the car is below its reference speed)
    slowing = plan.share("brake") + plan.share("evasive")
    assert (slowing > 0.5) == extra_modes_win, [(m.name, m.weight) for m in plan.modes]
    assert plan.mode_relief == (relief == "always")


def test_an_obstacle_in_the_lane_keeps_the_relief():
    plan = MultiModalMPPI(SETTINGS, v_ref_mps=V_REF_MPS).step(ego(), OWN_LANE)
    assert plan.mode_relief and plan.share("brake") > 0.5


def test_mode_relief_setting_is_checked():
    with pytest.raises(ValueError, match="mode_relief"):
        MPPISettings(mode_relief="sometimes")
