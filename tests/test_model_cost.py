"""Cost terms: zero when inactive, positive and monotone when violated; obstacles move with k."""

import numpy as np
import pytest

from model import Limits, ReferencePath, VehicleParams, build_step
from model.cost import TERMS
from model.params import GRAVITY_MPS2
from model.vehicle import NX, State

SM = build_step(n_obstacles=2)
SMOOTH = build_step(n_obstacles=2, smooth=True)
LIM = Limits()


def terms(x, u=(0.0, 0.0), k=0, model=SM, **pack):
    pack.setdefault("v_ref_mps", 20.0)
    vals = np.asarray(model.terms(x, np.asarray(u, float), k, model.default_p(**pack))).ravel()
    return dict(zip(TERMS, vals, strict=True))


def state(**kw):
    x = np.zeros(NX)
    x[State.VX] = 20.0
    x[State.THETA] = 0.0
    for name, value in kw.items():
        x[State[name.upper()]] = value
    return x


def test_nominal_driving_costs_nothing():
    t = terms(state())
    assert all(v == pytest.approx(0.0, abs=1e-9) for v in t.values()), t


# (term, state field, values inside the limit, values beyond it in increasing violation)
INDICATORS = [
    ("steer_limit", "delta", [0.0, 0.49, -0.49], [0.51, -0.6]),
    ("accel_limit", "ax", [0.0, 2.9, -8.9], [3.1, -9.5]),
    ("sideslip_limit", "vy", [0.0, 2.7, -2.7], [3.0, -4.0]),  # atan(vy/20) vs 0.14 rad
    ("yaw_rate_limit", "r", [0.0, 0.45, -0.45], [0.5, -0.7]),  # mu g / vx = 0.49 rad/s
    ("low_speed", "vx", [20.0, 1.1], [0.9, -1.0]),
]


@pytest.mark.parametrize("term, field, inside, beyond", INDICATORS)
def test_indicator_terms(term, field, inside, beyond):
    for v in inside:
        assert terms(state(**{field: v}))[term] == 0.0, (field, v)
    for v in beyond:
        assert terms(state(**{field: v}))[term] == 1.0, (field, v)
    smooth = [terms(state(**{field: v}), model=SMOOTH)[term] for v in [inside[0], *beyond]]
    assert smooth[0] < 1e-3 and all(s > 0.5 for s in smooth[1:])


def test_friction_indicator_counts_axles():
    # braking at 9 m/s^2 on mu = 0.5 asks both axles for more than 0.95 mu F_z
    assert terms(state(ax=-8.9), vehicle=VehicleParams(mu=0.5))["friction_limit"] == 2.0
    assert terms(state(ax=-0.3 * GRAVITY_MPS2), vehicle=VehicleParams(mu=0.5))["friction_limit"] == 0.0
    # rear-wheel drive: accelerating 0.45 g on mu = 0.5 saturates only the rear axle
    assert terms(state(ax=0.45 * GRAVITY_MPS2), vehicle=VehicleParams(mu=0.5))["friction_limit"] == 1.0


def test_quadratic_terms_monotone():
    for term, field, values in [
        ("contour", "y", [0.0, 0.5, 1.0, 2.0]),
        ("lag", "x", [0.0, 1.0, 3.0]),
        ("velocity_fast", "vx", [20.0, 21.0, 25.0, 40.0]),
        ("velocity_slow", "vx", [20.0, 19.0, 15.0, 1.0]),
    ]:
        vals = [terms(state(**{field: v}))[term] for v in values]
        assert vals[0] == pytest.approx(0.0, abs=1e-12) and np.all(np.diff(vals) > 0), (term, vals)
    # log-cosh is ~quadratic near zero, ~linear far away, and finite for huge errors
    t_far = terms(state(vx=200.0))
    assert t_far["velocity_fast"] == pytest.approx(180.0 - np.log(2.0), rel=1e-9)
    assert t_far["velocity_slow"] == 0.0
    # the two halves add up to the symmetric log cosh of the error
    for vx in (5.0, 19.5, 20.0, 23.0):
        both = terms(state(vx=vx))
        assert both["velocity_slow"] + both["velocity_fast"] == pytest.approx(np.log(np.cosh(vx - 20.0)))
    assert terms(state(), u=(0.5, 0.0))["steer_rate"] == pytest.approx(0.25)
    assert terms(state(), u=(0.0, -10.0))["jerk"] == pytest.approx(100.0)


def test_obstacle_term_only_inside_safety_distance_and_monotone():
    veh = VehicleParams()
    reach = veh.ego_circle_offsets_m[0] + veh.ego_radius_m + 1.0 + LIM.safe_dist_obstacle_m  # obstacle r = 1
    far = terms(state(), obstacles=[[reach + 0.05, 0.0, 0.0, 0.0, 1.0]])["obstacle"]
    assert far == 0.0
    gaps = [reach - 0.2, reach - 1.0, reach - 2.0]
    vals = [terms(state(), obstacles=[[g, 0.0, 0.0, 0.0, 1.0]])["obstacle"] for g in gaps]
    assert vals[0] > 0 and np.all(np.diff(vals) > 0)
    assert vals[0] == pytest.approx(0.2**2, rel=1e-9)  # only the front circle is inside D_safe


def test_obstacle_moves_with_step_index():
    dt = 0.05
    # an obstacle 40 m ahead closing at 20 m/s reaches the ego at time (k+1) dt = 2 s, i.e. k = 39
    obstacle = [[40.0, 0.0, -20.0, 0.0, 1.0]]
    at = {k: terms(state(), k=k, obstacles=obstacle, dt_s=dt)["obstacle"] for k in (0, 20, 39)}
    assert at[0] == 0.0 and at[20] == 0.0 and at[39] > 1.0


def test_inactive_obstacle_slots_cost_nothing():
    assert terms(state(), obstacles=[])["obstacle"] == 0.0


def test_road_edge_term_on_the_body_corners():
    path = ReferencePath.straight(left_edge_m=5.25, right_edge_m=-1.75)
    veh = VehicleParams()
    half_w = 0.5 * veh.body_width_m
    # straight: the two right corners touch the safe band when y - half width - edge = D
    limit = -1.75 + half_w + LIM.safe_dist_edge_m
    assert terms(state(y=limit + 0.01), path=path)["road_edge"] == 0.0
    vals = [terms(state(y=limit - d), path=path)["road_edge"] for d in (0.1, 0.5, 1.5)]
    assert np.all(np.diff(vals) > 0)
    assert vals[0] == pytest.approx(2 * 0.1**2, rel=1e-9)  # both right corners 0.1 m inside the band
    assert terms(state(y=5.25 - half_w - 0.1), path=path)["road_edge"] > 0
    # yawed 0.2 rad to the left at y = 3.9: only the front-left corner (3.9 + a sin + b cos) is in the band
    a, b = veh.body_corners_m[0]
    corner = 3.9 + a * np.sin(0.2) + b * np.cos(0.2)
    expected = max(0.0, corner - (5.25 - LIM.safe_dist_edge_m)) ** 2
    assert expected > 0
    assert terms(state(y=3.9, psi=0.2), path=path)["road_edge"] == pytest.approx(expected, rel=1e-9)


def test_body_model_derived_from_the_body_size():
    veh = VehicleParams(body_length_m=4.0, body_width_m=2.0, body_centre_ahead_of_cog_m=0.5)
    front, rear = veh.ego_circle_offsets_m
    assert (front, rear) == pytest.approx((1.5, -0.5))  # slice centres of [-1.5, 2.5]
    assert veh.ego_radius_m == pytest.approx(np.hypot(1.0, 1.0))  # half-diagonal of a 2 x 2 slice
    assert veh.body_corners_m[0] == pytest.approx((2.5, 1.0))
    assert veh.body_corners_m[3] == pytest.approx((-1.5, -1.0))


def test_weights_scale_terms_and_breakdown_sums_to_stage_cost():
    p = SM.default_p(obstacles=[[15.0, 0.5, 0.0, 0.0, 1.0]], v_ref_mps=25.0)
    x = state(y=0.7, delta=0.1)
    u = np.array([0.4, -3.0])
    x_next, cost = SM(x, u, 3, p)
    parts = np.asarray(SM.breakdown(x, u, 3, p)).ravel()
    assert parts.sum() == pytest.approx(cost, rel=1e-12)
    w = SM.layout.check(p)[SM.layout.slice("weights")]
    raw = np.asarray(SM.terms(x_next, u, 3, p)).ravel()
    np.testing.assert_allclose(parts, w * raw, rtol=1e-12)


def test_smooth_road_edge_term_follows_the_exact_one():
    smooth = build_step(smooth=True)
    path = ReferencePath.straight(left_edge_m=5.25, right_edge_m=-1.75)
    limit = -1.75 + 0.5 * VehicleParams().body_width_m + LIM.safe_dist_edge_m
    for depth in (0.5, 1.0):  # well inside the band: within the smoothing's w^2 / 4 per corner
        exact, soft = (terms(state(y=limit - depth), path=path, model=m)["road_edge"] for m in (SM, smooth))
        assert soft == pytest.approx(exact, rel=0.1)
    far = terms(state(y=limit + 0.5), path=path, model=smooth)["road_edge"]
    assert 0.0 <= far < 1e-3  # outside the band it fades to (almost) nothing


def test_a_weight_without_a_value_names_the_fix(monkeypatch):
    import model.cost as cost

    monkeypatch.setattr(cost, "TERMS", (*cost.TERMS, "foo"))
    with pytest.raises(KeyError, match=r"CostWeights field\(s\) \['foo'\] have no value in stage_terms"):
        build_step(n_obstacles=1)
