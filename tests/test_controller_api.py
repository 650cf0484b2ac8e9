"""The controllers' Python API as a user's own loop sees it (a review building on the API found each of
these): a plan's arrays are the caller's, `critical_obstacle` indexes the caller's rows, bad arguments are
errors naming the fix, warnings point at the caller's line."""

import warnings

import numpy as np
import pytest

from mmppi.controller import MPPI, MultiModalMPPI
from mmppi.settings import MPPISettings
from model.path import ReferencePath
from model.vehicle import NX, State
from scenarios import catalog
from scenarios.closed_loop import run_closed_loop

CONTROLLERS = [MultiModalMPPI, MPPI]


def ego(vx=20.0):
    x = np.zeros(NX)
    x[State.VX] = vx
    return x


@pytest.mark.parametrize("cls", CONTROLLERS)
def test_editing_a_returned_plan_does_not_change_the_next_step(cls):
    plans = []
    for edit in (False, True):
        ctl = cls(MPPISettings(samples=64), v_ref_mps=20.0)
        p = ctl.step(ego())
        if edit:
            p.u_plan[:, 1] = -25.0  # the caller post-processes its copy
        plans.append(ctl.step(p.x_plan[1]).u_applied)
    np.testing.assert_array_equal(plans[0], plans[1])


@pytest.mark.parametrize("cls", CONTROLLERS)
def test_critical_obstacle_indexes_the_callers_rows(cls):
    ctl = cls(MPPISettings(samples=64), v_ref_mps=20.0)  # two obstacle slots
    nan_row, near = [np.nan, 0.0, 0.0, 0.0, 1.0], [40.0, 0.0, 0.0, 0.0, 1.0]
    with pytest.warns(UserWarning, match="dropping 1 perceived obstacle"):
        plan = ctl.step(ego(), [nan_row, near])
    assert plan.critical_obstacle == 1  # not 0, the dropped row
    far, mid = [200.0, 3.5, 0.0, 0.0, 1.0], [120.0, 0.0, 0.0, 0.0, 1.0]
    with pytest.warns(UserWarning, match="3 obstacle rows"):
        plan = cls(MPPISettings(samples=64), v_ref_mps=20.0).step(ego(), [far, mid, near])
    assert plan.critical_obstacle == 2 and plan.tcpa_s == pytest.approx(2.0, abs=0.05)


@pytest.mark.parametrize("cls", CONTROLLERS)
def test_bad_step_arguments_raise_instead_of_braking(cls):
    ctl = cls(MPPISettings(samples=64), v_ref_mps=20.0)
    with pytest.raises(ValueError, match=r"6 pieces .* n_path_segments = 4 .*n_path_segments=6"):
        ctl.step(ego(), [], path=ReferencePath.from_pieces([(10.0, 0.0)] * 6))
    for bad in (np.nan, -5.0):
        with pytest.raises(ValueError, match="v_ref_mps .* finite speed >= 0"):
            ctl.step(ego(), [], v_ref_mps=bad)
    with pytest.raises(ValueError, match="v_ref_mps .* finite speed >= 0"):
        cls(MPPISettings(samples=64), v_ref_mps=-5.0)
    with pytest.raises(ValueError, match=r"state must have shape \(9,\)"):
        ctl.step(np.zeros((3, 3)))
    assert not ctl.step(ego()[None, :], None).fallback  # (1, nx) and no obstacles (None) are fine
    with pytest.raises(ValueError, match=r"input sequence must have shape \(T, nu\) = \(50, 2\)"):
        ctl.reset(np.zeros((2, 50)))  # transposed: reshaping it would interleave the inputs


def test_warnings_point_at_the_callers_line():
    ctl = MultiModalMPPI(MPPISettings(samples=64), v_ref_mps=20.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ctl.step(ego(), [[np.nan, 0.0, 0.0, 0.0, 1.0]])
    assert [w.filename for w in caught] == [__file__]


def test_a_run_refuses_a_seed_that_its_settings_contradict():
    scenario = catalog.load("dlc-ttc2.0").with_overrides(speed_mps=10.0)
    settings = MPPISettings(samples=64)
    for key, value in (("seed", 1), ("samples", 512), ("backend", "casadi")):
        with pytest.raises(ValueError, match=f"{key}=.* and settings.{key} = .* disagree"):
            run_closed_loop(scenario, "mppi", settings=settings, **{key: value})
    s = run_closed_loop(scenario, "mppi", seed=3, settings=settings.replace(seed=3)).summary
    assert (s["seed"], s["samples"]) == (3, 64)
    from scenarios.runner import run_one
    from scenarios.sweep import SweepSpec

    # the layers above take the settings' values when none are given (their defaults were c, 0, 2600)
    one = run_one("dlc-ttc2.0", "mppi", settings=settings, verbose=False, speed_mps=10.0)
    assert one.summary["samples"] == 64
    with pytest.raises(ValueError, match="--setting samples=64 and the sweep's samples = 2600 disagree"):
        SweepSpec(("dlc-ttc2.0",), controllers=("mppi",), overrides=(("samples", 64),)).check()


def test_a_float32_controller_warns_once_far_from_the_origin():
    ctl = MPPI(MPPISettings(samples=64), v_ref_mps=20.0)
    far = ego()
    far[State.X], far[State.Y] = 6e5, 6e5  # UTM-like coordinates
    with pytest.warns(UserWarning, match=r"\(600000, 600000\) m; float32 .*re-centre"):
        ctl.step(far)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ctl.step(far)  # once
        MPPI(MPPISettings(samples=64, dtype="float64"), v_ref_mps=20.0).step(far)
        MPPI(MPPISettings(samples=64), v_ref_mps=20.0).step(ego())


def test_a_controller_without_obstacle_slots_says_it_is_blind():
    ctl = MPPI(MPPISettings(samples=64, n_obstacles=0), v_ref_mps=20.0)
    with pytest.warns(UserWarning, match=r"no obstacle slots \(n_obstacles = 0\): the controller is blind"):
        plan = ctl.step(ego(), [[40.0, 0.0, 0.0, 0.0, 1.0]])
    assert plan.critical_obstacle is None


def test_raise_errors_lets_an_error_inside_a_step_through(monkeypatch):
    ctl = MPPI(MPPISettings(samples=64), v_ref_mps=20.0)
    monkeypatch.setattr(ctl, "_step", lambda *a: 1 / 0)
    with pytest.warns(UserWarning, match="braking fallback: ZeroDivisionError"):
        assert ctl.step(ego()).fallback  # the default: the loop goes on, braking
    ctl.raise_errors = True
    with pytest.raises(ZeroDivisionError):
        ctl.step(ego())
