"""Importance weights (eq. 1) and effective sample size."""

import numpy as np
import pytest

from mmppi.weights import effective_sample_size, importance_weights


def test_weights_sum_to_one_and_favour_low_cost(rng):
    costs = rng.uniform(100, 200, 500)
    w, rho = importance_weights(costs, 10.0)
    assert w.sum() == pytest.approx(1.0) and rho == costs.min()
    assert np.argmax(w) == np.argmin(costs)
    order = np.argsort(costs)
    assert np.all(np.diff(w[order]) <= 1e-15)  # monotone decreasing in cost


def test_invariant_to_cost_offset(rng):
    costs = rng.uniform(0, 50, 300)
    w1, _ = importance_weights(costs, 5.0)
    w2, _ = importance_weights(costs + 1e6, 5.0)  # a huge offset must not underflow everything
    np.testing.assert_allclose(w1, w2, rtol=1e-9)


def test_temperature_limits(rng):
    costs = rng.uniform(0, 10, 100)
    w_cold, _ = importance_weights(costs, 1e-6)
    assert w_cold[np.argmin(costs)] == pytest.approx(1.0)
    assert effective_sample_size(w_cold) == pytest.approx(1.0)
    w_hot, _ = importance_weights(costs, 1e9)
    np.testing.assert_allclose(w_hot, 1 / 100, rtol=1e-6)
    assert effective_sample_size(w_hot) == pytest.approx(100.0, rel=1e-6)


def test_non_finite_costs_get_zero_weight():
    costs = np.array([3.0, np.nan, 1.0, np.inf, -np.inf * 0])
    w, rho = importance_weights(costs, 1.0)
    assert rho == 1.0 and w[1] == 0 and w[3] == 0 and w[4] == 0 and w.sum() == pytest.approx(1.0)
    assert importance_weights(np.array([np.nan, np.inf]), 1.0) == (None, pytest.approx(np.nan, nan_ok=True))


def test_bad_temperature():
    with pytest.raises(ValueError, match="lambda"):
        importance_weights(np.zeros(3), 0.0)
