"""The CommonRoad single-track drift model behind the plant interface (optional `commonroad` extra)."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

pytest.importorskip("vehiclemodels")

from scenarios.commonroad_plant import CommonRoadPlant  # noqa: E402
from scenarios.plant import DoubleTrackPlant  # noqa: E402
from scenarios.plant_params import GRAVITY_MPS2  # noqa: E402


def test_straight_driving_and_interface_parity():
    cr, dt = CommonRoadPlant(mu=1.0), DoubleTrackPlant(mu=1.0)
    for plant in (cr, dt):
        plant.reset(x_m=1.0, y_m=2.0, psi_rad=0.3, speed_mps=20.0)
        plant.advance(0.0, 0.0, 0.5)
    a, b = cr.state, dt.state
    assert a.__dataclass_fields__.keys() == b.__dataclass_fields__.keys()
    assert a.psi_rad == pytest.approx(0.3, abs=1e-3)  # CommonRoad tyre offsets: slight pull
    assert a.x_m == pytest.approx(b.x_m, abs=0.1) and a.y_m == pytest.approx(b.y_m, abs=0.1)
    assert cr.footprint().shape == (4, 2)


def test_yaw_response_is_close_to_the_double_track_plant_at_small_steer():
    rates = []
    for plant in (CommonRoadPlant(mu=1.0), DoubleTrackPlant(mu=1.0)):
        plant.reset(speed_mps=20.0)
        plant.advance(0.02, 0.0, 2.0)
        rates.append(plant.state.r_radps)
    print(f"yaw rate at 20 m/s, 0.02 rad: CommonRoad {rates[0]:.4f}, double track {rates[1]:.4f} rad/s")
    assert rates[0] == pytest.approx(rates[1], rel=0.15)


def test_full_braking_stops_finite_and_stays_stopped():
    plant = CommonRoadPlant(mu=1.0)
    plant.reset(speed_mps=100 / 3.6)
    while plant.state.speed_mps > 0.01 and plant.t_s < 8:
        plant.step(0.0, -11.0)
    s = plant.state
    print(f"CommonRoad braking from 100 km/h: {s.x_m:.1f} m in {s.t_s:.2f} s, drift {s.y_m:.2f} m")
    assert s.t_s < 6 and 38 < s.x_m < 70
    plant.advance(0.3, -11.0, 1.0)
    assert plant.state.speed_mps < 0.05 and np.all(np.isfinite(plant._x))


def test_random_inputs_stay_finite(rng):
    plant = CommonRoadPlant(mu=float(rng.uniform(0.3, 1.0)))
    plant.reset(speed_mps=float(rng.uniform(0.0, 30.0)))
    for _ in range(100):
        plant.advance(float(rng.uniform(-0.6, 0.6)), float(rng.uniform(-12.0, 5.0)), 0.05)
        s = plant.state
        assert all(math.isfinite(v) for v in (s.x_m, s.y_m, s.vx_mps, s.vy_mps, s.r_radps))


@pytest.mark.parametrize("mu", [1.0, 0.3])
def test_full_throttle_from_standstill_keeps_the_rear_wheels_near_rolling(mu):
    # Traction control on the driven (rear) axle: without it the rear wheels spun to ~2300 m/s on mu = 0.3
    # and the car did not move.
    plant = CommonRoadPlant(mu=mu)
    plant.reset(speed_mps=0.0)
    max_slip = 0.0
    for _ in range(500):  # 5 s
        plant.advance(0.0, plant.params.accel.max_value, 0.01)
        s = plant.state
        if plant.t_s > 1.0:
            surface = s.wheel_speed_radps * plant._p.R_w
            max_slip = max(max_slip, float(np.max(np.abs(surface - s.vx_mps)) / max(s.vx_mps, 1.0)))
    p = plant._p
    traction = min(mu * GRAVITY_MPS2 * p.a / (p.a + p.b), plant.params.accel.max_value)  # rear axle's share
    print(f"CommonRoad full throttle from rest, mu={mu}: {s.speed_mps:.2f} m/s after 5 s "
          f"(rear-axle traction {traction:.2f} m/s^2), max slip {max_slip:.3f}")
    assert max_slip < 0.25 and np.all(np.isfinite(plant._x))
    assert s.speed_mps > 0.8 * traction * 5.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize(("method", "names"), [
    ("step", ("steer_cmd_rad", "accel_cmd_mps2")),
    ("advance", ("steer_cmd_rad", "accel_cmd_mps2", "duration_s")),
    ("reset", ("x_m", "y_m", "psi_rad", "speed_mps", "steer_rad", "accel_mps2")),
])
def test_non_finite_arguments_are_rejected_by_name(method, names, bad):
    plant = CommonRoadPlant()
    plant.reset(speed_mps=10.0)
    before = list(plant._x)
    good = {"duration_s": 0.01, "speed_mps": 10.0}
    for name in names:
        args = {n: good.get(n, 0.0) for n in names}
        args[name] = bad
        with pytest.raises(ValueError, match=re.escape(f"{name} = {bad!r}")):
            getattr(plant, method)(**args)
        assert plant._x == before and plant.t_s == 0.0
