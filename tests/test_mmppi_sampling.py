"""Samplers: layout, moments, agreement with the scipy reference, lower discrepancy than pseudo-random."""

import numpy as np
import pytest
from scipy import stats
from scipy.stats import qmc

from mmppi.sampling import GaussianSampler, SobolSampler

SIGMA = np.array([0.3, 5.0])


def test_sobol_c_kernel_matches_scipy_reference(rng):
    seed = int(rng.integers(1 << 30))
    fast = SobolSampler(50, SIGMA, 1024, "c", "float32", seed=seed)
    ref = SobolSampler(50, SIGMA, 1024, "numpy", "float64", seed=seed)  # same table, same shifts
    counts = [1024, 300, 700]
    a, b = fast.sample(counts), ref.sample(counts)
    assert a.shape == (50, 2, 2024) and a.dtype == np.float32
    err = np.abs(a - b) / SIGMA[None, :, None]
    assert err.max() < 2e-5, f"worst |z - ndtri| {err.max():.2e}"


def test_gaussian_c_kernel_matches_the_numpy_reference(rng):
    seed = int(rng.integers(1 << 30))
    fast = GaussianSampler(50, SIGMA, "c", "float32", seed=seed)
    ref = GaussianSampler(50, SIGMA, "numpy", "float64", seed=seed)  # the casadi backend's sampler
    for counts in ([1024, 0, 300, 77], [5]):  # two calls: the same key sequence
        a, b = fast.sample(counts), ref.sample(counts)
        err = np.abs(a - b) / SIGMA[None, :, None]
        assert err.max() < 2e-5, f"worst |z - ndtri| {err.max():.2e}"


def test_sobol_is_freshly_randomised_each_call():
    s = SobolSampler(50, SIGMA, 512, "c", seed=1)
    a, b = s.sample([512]).copy(), s.sample([512])
    assert not np.allclose(a, b)
    # and two modes in one call get different shifts
    two = s.sample([256, 256])
    assert not np.allclose(two[:, :, :256], two[:, :, 256:])


def test_sobol_moments_better_than_pseudo_random(rng):
    K = 1024
    sob = SobolSampler(50, SIGMA, K, "c", seed=int(rng.integers(1 << 30))).sample([K]).reshape(100, K)
    gau = GaussianSampler(50, SIGMA, "c", seed=int(rng.integers(1 << 30))).sample([K]).reshape(100, K)
    sig = np.tile(SIGMA, 50)[:, None]
    z_sob, z_gau = sob / sig, gau / sig
    for z in (z_sob, z_gau):
        assert np.abs(z.mean(axis=1)).max() < 0.2 and np.abs(z.std(axis=1) - 1).max() < 0.15
    # quasi-Monte Carlo: the per-dimension mean error is far below the pseudo-random 1/sqrt(K)
    assert np.abs(z_sob.mean(axis=1)).mean() < 0.3 * np.abs(z_gau.mean(axis=1)).mean()
    assert stats.kstest(z_gau[7], "norm").pvalue > 1e-4


def test_sobol_lower_discrepancy_than_pseudo_random(rng):
    K = 512
    seed = int(rng.integers(1 << 30))
    sob = SobolSampler(50, SIGMA, K, "c", "float64", seed=seed).sample([K]).reshape(100, K)
    gau = GaussianSampler(50, SIGMA, "c", "float64", seed=seed).sample([K]).reshape(100, K)
    sig = np.tile(SIGMA, 50)[:, None]
    dims = slice(0, 6)  # centred L2-discrepancy is O(K^2 d); six dimensions suffice to tell them apart
    d_sob = qmc.discrepancy(stats.norm.cdf(sob[dims] / sig[dims]).T)
    d_gau = qmc.discrepancy(stats.norm.cdf(gau[dims] / sig[dims]).T)
    assert d_sob < 0.5 * d_gau, (d_sob, d_gau)


def test_gaussian_hash_sampler_is_reproducible_and_independent():
    a = GaussianSampler(50, SIGMA, "c", seed=3)
    b = GaussianSampler(50, SIGMA, "c", seed=3)
    x1, x2 = a.sample([800]).copy(), b.sample([800])
    np.testing.assert_array_equal(x1, x2)
    z = x1.reshape(100, 800) / np.tile(SIGMA, 50)[:, None]
    corr = np.corrcoef(z[:10])
    assert np.abs(corr - np.eye(10)).max() < 0.15
    assert not np.allclose(a.sample([800]), x1)  # next call, new numbers


def test_sampler_errors():
    with pytest.raises(ValueError, match="sigma"):
        SobolSampler(50, [-1.0, 1.0], 64)
    s = SobolSampler(10, SIGMA, 64)
    with pytest.raises(ValueError, match="Sobol table"):
        s.sample([65])
    with pytest.raises(ValueError, match="shape"):
        s.sample([10], out=np.zeros((10, 2, 11), np.float32))


def test_the_c_kernels_are_built_by_the_constructor_not_the_first_sample():
    # a cold build cache (a fresh machine) must cost the constructor, not the first control step's solve
    from mmppi import sampling

    sampling._c_library.cache_clear()
    GaussianSampler(50, np.array([0.5, 2.0]), backend="c")
    assert sampling._c_library.cache_info().currsize == 1
    sampling._c_library.cache_clear()
    SobolSampler(50, np.array([0.5, 2.0]), max_block=64, backend="c")
    assert sampling._c_library.cache_info().currsize == 1
