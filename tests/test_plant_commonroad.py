"""The CommonRoad single-track drift model behind the plant interface (optional `commonroad` extra)."""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("vehiclemodels")

from scenarios.commonroad_plant import CommonRoadPlant  # noqa: E402
from scenarios.plant import DoubleTrackPlant  # noqa: E402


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
