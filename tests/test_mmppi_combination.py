"""The paper's mode combination (one softmax over all samples, each scored by its own mode's cost), its safety
guard, the encounter latch, the baseline's sampling and the ablations, on crafted costs and states."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import ego_state

from codegen import RolloutResult
from mmppi.controller import MPPI, SAFETY_TERMS, MPPIZero, MultiModalMPPI, default_mode_weights
from mmppi.evaluator import rollout_evaluator
from mmppi.evasive import evasive_mode
from mmppi.modes import MISS_HOLD_S, MODES, STOP_HOLD_S, ModeActivation
from mmppi.plan import ModeStats
from mmppi.settings import MPPISettings
from mmppi.weights import block_stats, importance_weights, mode_shares, overall_ess
from model import CostWeights, Limits, ReferencePath, VehicleParams
from model.vehicle import State

SETTINGS = MPPISettings(samples=1024, seed=3)
OBSTACLE_AHEAD = np.array([[45.0, 0.0, 0.0, 0.0, 1.0]])  # 1.8 s ahead at 25 m/s: every mode active


def ego(vx=25.0, **kw):
    return ego_state(vx, **kw)


def test_two_level_softmax_equals_one_softmax_over_all_samples(rng):
    costs = np.concatenate([rng.uniform(300, 900, 400), rng.uniform(100, 700, 200),
                            rng.uniform(50, 2000, 200)])
    u = rng.normal(size=(6, len(costs)))
    lam = 25.0
    w_all, _ = importance_weights(costs, lam)  # eq. 1 over all K with one rho
    blocks = [slice(0, 400), slice(400, 600), slice(600, 800)]
    stats = [block_stats(costs[b], lam) for b in blocks]
    shares = mode_shares([s[1] for s in stats], [s[2] for s in stats], lam)
    for b, a in zip(blocks, shares, strict=True):
        assert w_all[b].sum() == pytest.approx(a, rel=1e-9)  # a mode's share is the sum of its weights
    blend = sum(a * (u[:, b] @ s[0]) for a, b, s in zip(shares, blocks, stats, strict=True))
    np.testing.assert_allclose(blend, u @ w_all, rtol=1e-9, atol=1e-12)  # u = sum_k w_k u_k
    ess = overall_ess(shares, [s[3] for s in stats])
    assert ess == pytest.approx(1.0 / np.sum(w_all**2), rel=1e-9)


class _OffsetEvaluator:
    """The real evaluator with a constant added to every sample cost of some mode blocks (crafted costs)."""

    def __init__(self, ev, offsets):
        self.ev, self.offsets = ev, offsets

    def __getattr__(self, name):  # backend, dtype, horizon, sizes, alloc: the real evaluator's
        return getattr(self.ev, name)

    def __call__(self, x0, u_mean, eps, group, p, *args, **kwargs):
        res = self.ev(x0, u_mean, eps, group, p, *args, **kwargs)
        if len(group) == SETTINGS.samples:  # the sampling call, not a re-roll
            names = self.names(len(u_mean))
            res = RolloutResult(res.cost + np.array([self.offsets.get(n, 0.0) for n in names])[group],
                                res.u_used, res.traj)
        return res

    @staticmethod
    def names(n):
        return list(MODES[:n])


@pytest.mark.parametrize("winner", ["brake", "accel", "evasive"])
def test_the_mode_with_the_lowest_own_cost_gets_the_largest_share(winner):
    # every other mode's samples cost 1e6 more (far more than any collision): the winner carries the weight
    offsets = {m: 0.0 if m == winner else 1e6 for m in MODES}
    ev = _OffsetEvaluator(rollout_evaluator("c", "float32", 50), offsets)
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=25.0, evaluator=ev)
    plan = ctl.step(ego(25.0), OBSTACLE_AHEAD)
    shares = {m.name: m.weight for m in plan.modes}
    assert plan.selected == winner and shares[winner] > 0.99, shares
    assert sum(shares.values()) == pytest.approx(1.0)
    assert plan.ess >= 1.0 and plan.modes_active_reason == "tcpa"


def test_guard_rejects_a_blend_of_two_opposite_swerves_that_collides():
    # obstacle dead ahead on a wide road; swerving left and right are mirror images with equal shares
    path = ReferencePath.straight(left_edge_m=7.0, right_edge_m=-7.0)
    obstacle = np.array([40.0, 0.0, 0.0, 0.0, 1.0])
    ctl = MultiModalMPPI(SETTINGS, path=path, v_ref_mps=25.0)
    x = ego(25.0)
    p, _ = ctl.task.params(x, obstacle[None])
    ctl.ws.load(x, p, {})  # the state and parameters the re-rolls start from
    left, _ = evasive_mode(x, obstacle, path, ctl.vehicle, ctl.limits, 50, 0.05)
    right = left * [-1, 1]  # its mirror image
    ok = [ModeStats("evasive", slice(0, 1), 100.0, 0.0, 1.0, left),
          ModeStats("brake", slice(1, 2), 100.0, 0.0, 1.0, right)]
    ev = ctl.ws.combine(ok, 10.0)
    u, x_plan, _, guard = ctl._guard(ev, ok)
    assert ev.shares == pytest.approx([0.5, 0.5])
    assert guard in ("evasive", "brake")  # the average would drive into the obstacle: one side is taken
    assert np.abs(x_plan[:, State.Y]).max() > 2.0
    assert ev.safety[1:].max() < 1.0  # each swerve alone is safe
    assert ev.safety[0] > ev.safety[1:].max() + SETTINGS.guard_tolerance  # and the average is not


def test_guard_keeps_a_safe_blend():
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=25.0)
    x = ego(25.0)
    p, _ = ctl.task.params(x, np.zeros((0, 5)))
    ctl.ws.load(x, p, {})
    straight, slower = np.zeros((50, 2)), np.zeros((50, 2))
    slower[:4, 1] = -5.0  # gentle braking: both plans and their blend are safe on a free road
    ok = [ModeStats("prior", slice(0, 1), 10.0, 0.0, 1.0, straight),
          ModeStats("brake", slice(1, 2), 10.0, 0.0, 1.0, slower)]
    ev = ctl.ws.combine(ok, 10.0)
    u, _, _, guard = ctl._guard(ev, ok)
    assert guard == "" and u == pytest.approx(0.5 * (straight + slower))


def test_guard_refuses_when_no_candidate_has_a_finite_safety_cost():
    # all re-rolls non-finite: "inf <= inf + tolerance" must not pass the combination off as safe; the
    # step falls back to braking, flagged
    ctl = MultiModalMPPI(SETTINGS, v_ref_mps=25.0)
    x = ego(25.0)
    p, _ = ctl.task.params(x, np.zeros((0, 5)))
    ctl.ws.load(x, p, {})
    ok = [ModeStats("prior", slice(0, 1), 10.0, 0.0, 1.0, np.zeros((50, 2)))]
    ev = dataclasses.replace(ctl.ws.combine(ok, 10.0), safety=np.array([np.nan, np.inf]))
    with pytest.raises(FloatingPointError, match="non-finite safety cost"):
        ctl._guard(ev, ok)


def test_mode_cost_variants_keep_every_safety_term():
    nominal = CostWeights()
    for name, w in default_mode_weights(nominal).items():
        for term in SAFETY_TERMS:
            assert getattr(w, term) == getattr(nominal, term), (name, term)
    variants = default_mode_weights(nominal)
    assert variants["brake"].velocity_slow == 0 and variants["brake"].low_speed == 0
    assert variants["accel"].velocity_fast == 0 and variants["accel"].velocity_slow == nominal.velocity_slow


def test_encounter_latches_while_braking_raises_the_tcpa():
    veh, lim = VehicleParams(), Limits()
    act = ModeActivation(tcpa_threshold_s=2.0)
    obstacle = np.array([[40.0, 0.0, 0.0, 0.0, 1.0]])
    assert act.update(ego(25.0), obstacle, veh, lim).reason == "tcpa"  # TCPA 1.6 s
    slow = act.update(ego(5.0, x=20.0), obstacle, veh, lim)  # braked: TCPA 4 s, still on a collision course
    assert slow.critical and slow.reason == "latched" and slow.tcpa_s > 2.0
    for _ in range(3):
        stopped = act.update(ego(0.0, x=30.0), obstacle, veh, lim)
    assert stopped.critical  # at rest before it: still latched until the stop is held 0.5 s
    for _ in range(10):
        stopped = act.update(ego(0.0, x=30.0), obstacle, veh, lim)
    assert not stopped.critical  # stopped for 0.5 s: the encounter is over
    act.reset()
    assert act.update(ego(25.0), obstacle, veh, lim).critical
    passed = act.update(ego(25.0, x=45.0, y=3.5), obstacle, veh, lim)  # beside it: closest approach now
    passed = act.update(ego(25.0, x=50.0, y=3.5), obstacle, veh, lim)  # beyond it: receding
    assert not passed.critical


def test_encounter_ends_when_the_course_misses_the_obstacle():
    veh, lim = VehicleParams(), Limits()
    act = ModeActivation()
    obstacle = np.array([[40.0, 0.0, 0.0, 0.0, 1.0]])
    assert act.update(ego(25.0), obstacle, veh, lim).critical
    braked = ego(10.0, x=15.0)  # TCPA 2.5 s: still active, latched (on a collision course)
    assert act.update(braked, obstacle, veh, lim).reason == "latched"
    heading_away = ego(25.0, x=-15.0, psi=0.3)  # TCPA 2.1 s, heading 16 m past it
    for _ in range(int(round(MISS_HOLD_S / act.dt_s)) - 1):
        assert act.update(heading_away, obstacle, veh, lim).reason == "latched"
    assert not act.update(heading_away, obstacle, veh, lim).critical and not act.latched  # missed 0.5 s


def test_one_step_off_course_does_not_end_the_encounter():
    # braking raised the TCPA above 2 s: an encounter that ended here could not start again
    veh, lim = VehicleParams(), Limits()
    act = ModeActivation()
    obstacle = np.array([[50.0, 0.0, 0.0, 0.0, 1.0]])
    assert act.update(ego(30.0), obstacle, veh, lim).reason == "tcpa"  # TCPA 1.7 s
    assert act.update(ego(8.0, x=20.0), obstacle, veh, lim).reason == "latched"  # TCPA 3.8 s
    assert act.update(ego(8.0, x=21.0, psi=0.2), obstacle, veh, lim).reason == "latched"  # DCPA 5.8 m
    assert act.update(ego(7.0, x=22.0), obstacle, veh, lim).reason == "latched"  # on course again
    beyond = ego(25.0, x=55.0)  # passed: nothing approaches, over at once
    assert not act.update(beyond, obstacle, veh, lim).critical and not act.latched


def test_an_obstacle_merely_ahead_does_not_hold_an_encounter_past_its_obstacle():
    veh, lim = VehicleParams(), Limits()
    act = ModeActivation()
    a = [40.0, 0.0, 0.0, 0.0, 1.0]
    parked = [190.0, 9.0, 0.0, 0.0, 1.0]  # far ahead, beside the road: approaching, never on course
    obstacles = np.array([a, parked])
    assert act.update(ego(25.0), obstacles, veh, lim).critical
    assert not act.update(ego(25.0, x=50.0), obstacles, veh, lim).critical  # A passed: over at once


def test_a_stopped_ego_meets_only_moving_obstacles():
    veh, lim = VehicleParams(), Limits()
    act = ModeActivation()
    still = ego(0.0)
    oncoming = np.array([[15.0, 0.0, -10.0, 0.0, 1.0]])  # TCPA 1.5 s, head-on
    creeping_to_wall = np.array([[0.08, 0.0, 0.0, 0.0, 1.0]])  # TCPA 1.6 s at 0.05 m/s
    for _ in range(int(round(STOP_HOLD_S / act.dt_s)) + 1):
        act.update(still, np.zeros((0, 5)), veh, lim)
    assert act.update(ego(0.05), creeping_to_wall, veh, lim).critical is False
    assert act.update(still, oncoming, veh, lim).reason == "tcpa"
    passing = np.array([[6.0, 0.0, 0.0, 0.0, 1.0], [15.0, 8.0, -10.0, 0.0, 1.0]])  # B passes 8 m beside
    assert act.update(still, passing, veh, lim).critical is False


def test_tcpa_alone_activates_by_default_and_dcpa_gate_is_an_option():
    veh, lim = VehicleParams(), Limits()
    beside = np.array([[45.0, 8.0, 0.0, 0.0, 1.0]])  # TCPA 1.8 s, passes 8 m beside
    assert ModeActivation().update(ego(25.0), beside, veh, lim).critical
    assert not ModeActivation(dcpa_gate=True).update(ego(25.0), beside, veh, lim).critical


def test_baseline_samples_without_a_zero_noise_sample():
    class Spy:
        def __init__(self, ev):
            self.ev, self.eps = ev, None

        def __getattr__(self, name):
            return getattr(self.ev, name)

        def __call__(self, x0, u_mean, eps, *args, **kwargs):
            if eps.shape[2] == SETTINGS.samples:
                self.eps = np.array(eps)
            return self.ev(x0, u_mean, eps, *args, **kwargs)

    first = {}
    for cls in (MPPI, MPPIZero, MultiModalMPPI):
        spy = Spy(rollout_evaluator("c", "float32", 50))
        cls(SETTINGS, v_ref_mps=25.0, evaluator=spy).step(ego(25.0), OBSTACLE_AHEAD)
        first[cls.name] = float(np.abs(spy.eps[:, :, 0]).max())
    assert first["mppi"] > 0  # the paper's baseline: every sample perturbed
    assert first["mppi-zero"] == 0 and first["mmppi"] == 0


def test_the_baseline_reports_no_active_modes():
    plan = MPPI(SETTINGS, v_ref_mps=25.0).step(ego(25.0), OBSTACLE_AHEAD)
    assert plan.tcpa_s < 2.0 and plan.modes_active_reason == ""
    assert MultiModalMPPI(SETTINGS, v_ref_mps=25.0).step(ego(25.0), OBSTACLE_AHEAD).modes_active_reason


def test_a_mode_with_a_zero_share_is_never_active():
    # mode_split (1, 0, 0, 0) used to pass validation and then raise in step(); the modes now simply stay off
    ctl = MultiModalMPPI(SETTINGS.replace(mode_split=(1.0, 0.0, 0.0, 0.0)), v_ref_mps=25.0)
    plan = ctl.step(ego(25.0), OBSTACLE_AHEAD)
    assert not plan.fallback and [m.active for m in plan.modes] == [True, False, False, False]
    only_brake = MultiModalMPPI(SETTINGS.replace(mode_split=(0.5, 0.5, 0.0, 0.0)), v_ref_mps=25.0)
    plan = only_brake.step(ego(25.0), OBSTACLE_AHEAD)
    assert not plan.fallback and [m.active for m in plan.modes] == [True, True, False, False]


def test_nominal_reroll_ablation_runs_and_reports_its_blend_weights():
    ctl = MultiModalMPPI(SETTINGS.replace(combination="nominal-reroll"), v_ref_mps=25.0)
    plan = ctl.step(ego(25.0), OBSTACLE_AHEAD)
    assert not plan.fallback and sum(m.weight for m in plan.modes) == pytest.approx(1.0)
    assert all(math.isfinite(m.nominal_cost) for m in plan.modes if m.active)
