"""Controllers open loop: planning improves, avoids obstacles, modes help, bad input falls back."""

import warnings

import numpy as np
import pytest
from conftest import ego_state

from codegen import RolloutResult
from mmppi.controller import MPPI, MultiModalMPPI
from mmppi.evaluator import rollout_evaluator
from mmppi.modes import MODES
from mmppi.settings import MPPISettings
from model import ReferencePath, VehicleParams
from model.vehicle import NX, Input, State

SETTINGS = MPPISettings(samples=1024, seed=7)


def ego(vx=25.0, **kw):
    return ego_state(vx, **kw)


def min_gap(x_plan, obstacle, dt=0.05):
    """Smallest ego-circle to obstacle-circle gap [m] along a predicted trajectory."""
    veh = VehicleParams()
    gaps = []
    for k, x in enumerate(x_plan[1:]):
        ox, oy = obstacle[0] + obstacle[2] * (k + 1) * dt, obstacle[1] + obstacle[3] * (k + 1) * dt
        for off in veh.ego_circle_offsets_m:
            cx, cy = x[State.X] + off * np.cos(x[State.PSI]), x[State.Y] + off * np.sin(x[State.PSI])
            gaps.append(np.hypot(cx - ox, cy - oy) - veh.ego_radius_m - obstacle[4])
    return min(gaps)


def test_repeated_steps_lower_cost_and_avoid_obstacle():
    obstacle = np.array([45.0, 0.0, 0.0, 0.0, 1.0])
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=25.0)
    x = ego(25.0)
    costs = []
    for _ in range(8):  # same state: each iteration starts from the previous solution, unshifted
        plan = ctl.step(x, [obstacle], shift=False)
        costs.append(plan.cost)
    assert all(m.active for m in plan.modes), "an obstacle 1.8 s ahead activates every mode"
    assert costs[-1] < costs[0], costs
    assert min_gap(plan.x_plan, obstacle) > 0.0
    assert plan.u_plan.shape == (50, 2) and plan.x_plan.shape == (51, NX)
    assert np.all(np.abs(plan.u_plan[:, Input.DELTA_RATE]) <= ctl.limits.max_steer_rate_radps + 1e-6)
    assert sum(m.samples for m in plan.modes) == SETTINGS.samples
    assert plan.rollouts.shape[1:] == (51, NX) and len(plan.rollout_modes) == len(plan.rollouts)


def test_no_obstacle_only_prior_and_tracks_speed():
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=25.0)
    for _ in range(5):
        plan = ctl.step(ego(20.0), shift=False)
    assert [m.active for m in plan.modes] == [True, False, False, False]
    assert plan.modes[0].samples == SETTINGS.samples
    assert plan.x_plan[-1, State.VX] > 21.0  # speeding up toward 25 m/s


def test_mmppi_not_worse_than_mppi_when_only_stopping_works():
    # a one-lane road blocked by a wide obstacle: swerving is infeasible, braking to a stop is the answer
    path = ReferencePath.straight(left_edge_m=1.75, right_edge_m=-1.75)
    wall = np.array([32.0, 0.0, 0.0, 0.0, 1.8])
    x = ego(20.0)
    results = {}
    for cls in (MultiModalMPPI, MPPI):
        ctl = cls(SETTINGS, path=path, v_ref_mps=20.0)
        for _ in range(3):
            plan = ctl.step(x, [wall], shift=False)
        results[cls.name] = plan
    mm, base = results["mmppi"], results["mppi"]
    assert mm.cost <= base.cost, (mm.cost, base.cost)
    assert min_gap(mm.x_plan, wall) > 0.0
    assert mm.x_plan[-1, State.VX] < 1.0  # it stops


def test_non_finite_state_falls_back_to_braking():
    ctl = MultiModalMPPI(SETTINGS)
    x = ego(20.0, ax=0.0)
    x[State.VY] = np.nan
    plan = ctl.step(x)
    assert plan.fallback and "state" in plan.status
    assert plan.u_applied[Input.DELTA_RATE] == 0 and plan.u_applied[Input.JERK] < 0


class _NaNEvaluator:
    """Wraps the real evaluator and poisons every cost (a model blowing up)."""

    def __init__(self, ev):
        self.ev = ev

    def __getattr__(self, name):
        return getattr(self.ev, name)

    def __call__(self, *args, **kwargs):
        res = self.ev(*args, **kwargs)
        return RolloutResult(np.full_like(res.cost, np.nan), res.u_used, res.traj)


@pytest.mark.parametrize("cls", [MPPI, MultiModalMPPI])
def test_all_non_finite_costs_fall_back(cls):
    ev = _NaNEvaluator(rollout_evaluator("c", "float32", 50))
    plan = cls(SETTINGS, evaluator=ev).step(ego(20.0), [[30.0, 0.0, 0.0, 0.0, 1.0]])
    assert plan.fallback and "non-finite" in plan.status and plan.u_applied[Input.JERK] < 0


def test_more_obstacles_than_slots_warns_once():
    ctl = MultiModalMPPI(SETTINGS)
    obs = [[30.0 + 10 * i, 0.0, 0.0, 0.0, 1.0] for i in range(4)]
    with pytest.warns(UserWarning, match="slots"):
        ctl.step(ego(20.0), obs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ctl.step(ego(20.0), obs)


def test_bad_state_shape_is_an_error():
    with pytest.raises(ValueError, match=r"\(9,\)"):
        MultiModalMPPI(SETTINGS).step(np.zeros(5))


@pytest.mark.parametrize(
    "field, value",
    [
        ("samples", 0),
        ("temperature", -1.0),
        ("backend", "fpga"),
        ("mode_split", (0.0, 1, 1, 1)),
        ("dtype", "float16"),
        ("sampler", "halton"),
        ("dt_s", float("nan")),
    ],
)
def test_settings_validation_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        MPPISettings(**{field: value})


def test_settings_toml(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[mppi]\nsamples = 512\nmode_split = [0.5, 0.1, 0.1, 0.3]\n")
    s = MPPISettings.from_toml(f)
    assert s.samples == 512 and s.mode_split == (0.5, 0.1, 0.1, 0.3)
    assert sum(s.mode_counts((True,) * len(MODES))) == 512
    f.write_text("[mppi]\nsample = 5\n")
    with pytest.raises(ValueError, match="sample"):
        MPPISettings.from_toml(f)
    f.write_text("[mpi]\nsamples = 512\n")  # a misspelled table is an error, not the defaults
    with pytest.raises(ValueError, match=r"\[mppi\]"):
        MPPISettings.from_toml(f)
