"""The OU process in Mercer modes: simulated moments against the closed form (claim T2), Euler-Maruyama against
its own closed-form moments and converging to the exact transition, function-space transitions against
N(e^{-s/2} x0, (1 - e^{-s}) K)."""
import numpy as np
import pytest

from bkediff_minimal import ou, spectra
from bkediff_minimal.kernels import matern_gram

LAM = np.array([0.5, 0.2, 0.05, 0.01])
A0 = np.array([1.0, -0.5, 2.0, 0.3])
N_MC = 100_000
Z = 4.5  # tolerance in standard errors: with ~40 comparisons a false alarm has probability ~3e-4


def mc_check(x, mean, var):
    """Sample mean and variance of x (N, modes) against (mean, var) within Z standard errors.

    SE(mean) = sqrt(var / N); SE(sample variance) = var sqrt(2 / (N - 1)) for a Gaussian."""
    n = x.shape[0]
    assert np.all(np.abs(x.mean(0) - mean) < Z * np.sqrt(var / n)), (x.mean(0), mean)
    assert np.all(np.abs(x.var(0, ddof=1) - var) < Z * var * np.sqrt(2 / (n - 1))), (x.var(0), var)


@pytest.mark.parametrize("s", [0.05, 0.7, 3.0])
def test_exact_transition_moments(s):
    x = ou.sample_transition(np.broadcast_to(A0, (N_MC, 4)), s, LAM, rng=0)
    mean, var = ou.transition_moments(A0, s, LAM)
    np.testing.assert_allclose(mean, np.exp(-s / 2) * A0)
    np.testing.assert_allclose(var, LAM * (1 - np.exp(-s)))
    mc_check(x, mean, var)


def test_stationary_variance_and_chained_transitions():
    np.testing.assert_array_equal(ou.stationary_variance(LAM), LAM)
    # chaining exact transitions is exact: 20 steps of 0.1 have the moments of one step of 2.0 (semigroup)
    path = ou.exact_path(np.broadcast_to(A0, (N_MC, 4)), LAM, 2.0, 20, rng=1)
    assert path.shape == (21, N_MC, 4)
    mean, var = ou.transition_moments(A0, 2.0, LAM)
    mc_check(path[-1], mean, var)
    # long time: forgets a0, variance -> lambda_k
    mean, var = ou.transition_moments(A0, 40.0, LAM)
    np.testing.assert_allclose(var, LAM, rtol=1e-12)
    np.testing.assert_allclose(mean, 0.0, atol=1e-8)


def test_euler_maruyama_matches_its_closed_form_moments():
    for n_steps in (4, 32):
        x = ou.euler_maruyama(np.broadcast_to(A0, (N_MC, 4)), LAM, 2.0, n_steps, rng=n_steps)
        mean, var = ou.euler_maruyama_moments(A0, LAM, 2.0, n_steps)
        mc_check(x, mean, var)


def test_euler_maruyama_converges_to_exact_with_first_order():
    mean_x, var_x = ou.transition_moments(A0, 2.0, LAM)
    errs = []
    for n in (8, 16, 32, 64, 128):
        mean, var = ou.euler_maruyama_moments(A0, LAM, 2.0, n)
        errs.append(max(np.max(np.abs(mean - mean_x)), np.max(np.abs(var - var_x))))
    errs = np.array(errs)
    ratios = errs[:-1] / errs[1:]
    np.testing.assert_allclose(ratios, 2.0, rtol=0.1)  # weak order 1: halving ds halves the error
    # and the simulated chain at a fine step agrees with the exact transition within MC error
    x = ou.euler_maruyama(np.broadcast_to(A0, (40_000, 4)), LAM, 2.0, 500, rng=7)  # O(ds) bias < 0.8 SE here
    mc_check(x, mean_x, var_x)
    path = ou.euler_maruyama(A0, LAM, 1.0, 5, rng=0, return_path=True)
    assert path.shape == (6, 4) and np.array_equal(path[0], A0)


def test_function_space_transition_has_colored_covariance():
    sp = spectra.matern_spectrum(12, 1.5, 0.3)
    K = matern_gram(sp.t, 1.5, 0.3)
    x0 = np.sin(2 * np.pi * sp.t)
    np.testing.assert_allclose(ou.from_modes(ou.to_modes(x0, sp), sp), x0, atol=1e-12)
    s, n = 0.8, 40_000
    x = ou.sample_function_transition(np.broadcast_to(x0[:, None], (n, 12, 1)), s, sp, rng=3)[..., 0]
    np.testing.assert_allclose(x.mean(0), np.exp(-s / 2) * x0, atol=Z * np.sqrt((1 - np.exp(-s)) / n))
    cov = np.cov(x.T)
    target = (1 - np.exp(-s)) * K
    # SE of a sample covariance entry: sqrt((S_ii S_jj + S_ij^2) / n)
    se = np.sqrt((np.outer(np.diag(target), np.diag(target)) + target**2) / n)
    assert np.all(np.abs(cov - target) < Z * se + 1e-12)
    one = ou.sample_function_transition(x0, s, sp, rng=0, n_modes=3)
    assert one.shape == x0.shape


def test_bad_input_raises():
    with pytest.raises(ValueError, match="s must be"):
        ou.transition_moments(A0, -1.0, LAM)
    with pytest.raises(ValueError, match="eigenvalues"):
        ou.transition_moments(A0, 1.0, np.array([0.1, -0.2]))
    with pytest.raises(ValueError, match="n_steps"):
        ou.euler_maruyama(A0, LAM, 1.0, 0)
    with pytest.raises(TypeError, match="rng"):
        ou.sample_transition(A0, 1.0, LAM, rng="seed")
    sp = spectra.matern_spectrum(6)
    with pytest.raises(ValueError, match="n_modes"):
        ou.sample_function_transition(np.zeros(6), 1.0, sp, n_modes=9)
