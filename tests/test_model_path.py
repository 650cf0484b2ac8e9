"""Reference path: numeric geometry, and the symbolic contouring / lag errors against it."""

import math

import casadi as ca
import numpy as np
import pytest

from model.path import ReferencePath, contouring_lag, lateral_offset, reference_point


def _symbolic_point(path: ReferencePath, n_slots: int = 4) -> ca.Function:
    theta = ca.SX.sym("theta")
    rows = path.padded(n_slots).tolist()
    return ca.Function("ref", [theta], [ca.vertcat(*reference_point(theta, rows))])


def test_arc_geometry_is_a_circle():
    radius = 50.0
    path = ReferencePath.from_pieces([(20.0, 0.0), (math.pi * radius / 2, 1 / radius), (30.0, 0.0)])
    # after the quarter circle the heading is +90 deg and the end is (20 + R, R)
    x, y, phi = path.point(np.array([20.0 + math.pi * radius / 2]))
    np.testing.assert_allclose([x[0], y[0], phi[0]], [20.0 + radius, radius, math.pi / 2], atol=1e-9)
    # every arc point is at distance R from the centre (20, R)
    s = np.linspace(20.0, 20.0 + math.pi * radius / 2, 17)
    x, y, _ = path.point(s)
    np.testing.assert_allclose(np.hypot(x - 20.0, y - radius), radius, rtol=1e-12)


def test_symbolic_reference_matches_numeric_everywhere():
    path = ReferencePath.from_pieces([(15.0, 0.0), (40.0, 0.02), (25.0, -0.03), (10.0, 0.0)])
    f = _symbolic_point(path)
    for s in np.linspace(-5.0, 120.0, 61):  # includes before the start and beyond the end
        num = np.array(path.point(np.array([s]))).ravel()
        np.testing.assert_allclose(np.asarray(f(s)).ravel(), num, atol=1e-9)


def test_contouring_and_lag_signs():
    theta, X, Y = ca.SX.sym("t"), ca.SX.sym("X"), ca.SX.sym("Y")
    rows = ReferencePath.straight().padded(1).tolist()
    ref = reference_point(theta, rows)
    f = ca.Function("e", [theta, X, Y], [ca.vertcat(*contouring_lag(X, Y, ref), lateral_offset(X, Y, ref))])
    e_c, e_l, d = np.asarray(f(10.0, 12.0, 1.5)).ravel()
    assert e_c == pytest.approx(-1.5)  # left of the path: negative contouring error
    assert d == pytest.approx(1.5)
    assert e_l == pytest.approx(-2.0)  # ahead of the reference point: negative lag error


def test_path_validation():
    with pytest.raises(ValueError, match="s_start_m must increase"):
        ReferencePath(np.array([[0, 0, 0, 0, 0], [0, 1, 0, 0, 0]]))
    with pytest.raises(ValueError, match="left_edge_m"):
        ReferencePath.straight(left_edge_m=-2.0, right_edge_m=-1.0)
    with pytest.raises(ValueError, match="length"):
        ReferencePath.from_pieces([(0.0, 0.0)])


def test_scalar_point_equals_the_vectorised_one():
    # the scalar fast path (plain floats, every control step) must agree with the numpy path everywhere,
    # before the start, on lines and arcs of both signs, at the joints and beyond the end
    path = ReferencePath.from_pieces([(20.0, 0.0), (30.0, 1 / 40.0), (25.0, -1 / 15.0), (10.0, 0.0)])
    for s in [-5.0, 0.0, 7.5, 20.0, 33.3, 50.0, 61.0, 75.0, 85.0, 120.0]:
        scalar = path.point(s)
        assert all(isinstance(v, float) for v in scalar)
        vector = [float(np.asarray(v).ravel()[0]) for v in path.point(np.array([s]))]
        assert np.allclose(scalar, vector, rtol=0, atol=1e-12), (s, scalar, vector)


def test_nearest_s_is_the_exact_closest_point_and_never_worse_than_the_grid_search():
    rng = np.random.default_rng(0)
    pieces = [(40, 0), (60, 1 / 50), (30, 0), (80, -1 / 30)]
    paths = [ReferencePath.straight(), ReferencePath.from_pieces(pieces)]
    for path in paths:
        for _ in range(300):
            s, d = rng.uniform(-10, 220), rng.uniform(-6, 6)
            px, py, phi = path.point(s)
            x, y = px - d * math.sin(phi), py + d * math.cos(phi)  # d to the left of the point at s
            near = path.nearest_s(x, y, s - 30, s + 30)
            grid = path.project(x, y, s, 30.0)
            assert math.dist(path.point(near)[:2], (x, y)) <= math.dist(path.point(grid)[:2], (x, y)) + 1e-9
            assert near == pytest.approx(s, abs=1e-6)  # |d| < 6 m is inside every arc's radius here
    arc = ReferencePath.from_pieces([(100, 1 / 20)])  # a circle of radius 20 about (0, 20), and more
    assert arc.nearest_s(0.0, 50.0, 0.0, 100.0) == pytest.approx(20 * math.pi, abs=1e-9)  # its top, (0, 40)
    assert arc.nearest_s(0.0, 50.0, 0.0, 40.0) == pytest.approx(40.0)  # the interval's end nearest to it
    assert arc.nearest_s(0.0, 50.0, 70.0, 100.0) == pytest.approx(70.0)
