"""DDPM's two reverse variances mode by mode (resolution.reverse_variance), against the matrix recursion, scipy's
generalized eigenvalues and the closed forms of the stationary chain."""
import numpy as np
import pytest
import scipy.linalg
import torch

from bkediff_minimal.diffusion import NoiseSchedule
from bkediff_minimal.kernels import time_grid
from bkediff_minimal.resolution import (
    TARGETS,
    exact_maps,
    gaussian_distances,
    make_noise,
    reverse_variance as rv,
    sampler_law,
)


def _law_and_noise(n, name="matched"):
    law = TARGETS[name]
    nz = make_noise("colored", n, torch.float64)
    return law, nz, law.cov_on(time_grid(n)), nz.cov.numpy()


def test_generalized_ratios_are_scipys_generalized_eigenvalues():
    _, _, S, C = _law_and_noise(24)
    np.testing.assert_allclose(rv.generalized_ratios(S, C), scipy.linalg.eigh(S, C, eigvals_only=True), rtol=1e-8)


@pytest.mark.parametrize("variance, last", rv.SETTINGS)
@pytest.mark.parametrize("name", ["matched", "rougher", "prior"])
def test_the_sum_over_modes_is_the_kl_of_the_matrix_recursion(variance, last, name):
    """Two methods: the scalar chain per generalized eigenvalue against sampler_law's n x n covariance recursion."""
    n, sch = 16, NoiseSchedule(100)
    law, nz, S, C = _law_and_noise(n, name)
    lw = sampler_law(*exact_maps(law, nz, sch), nz, sch, variance=variance, noise_at_last_step=last)
    matrix = gaussian_distances(np.zeros(n), S, lw["mean"].numpy(), lw["cov"].numpy())["kl_dm"]
    modes = rv.exact_kl(rv.generalized_ratios(S, C), sch, variance, last)["kl"]
    assert modes == pytest.approx(matrix, rel=1e-6, abs=1e-13)


@pytest.mark.parametrize("N", [25, 100, 1000])
def test_beta_t_is_exact_for_a_mode_whose_data_equal_the_noise(N):
    sch = NoiseSchedule(N)
    # with noise at every step the stationary chain is reversed exactly: rho(1) = 1
    assert rv.mode_ratio([1.0], sch, "fixed_large", True)[0] == pytest.approx(1.0, abs=1e-12)
    # without noise at t = 0 the last step keeps only alpha_0 of the variance: rho(1) = 1 - beta_0
    assert rv.mode_ratio([1.0], sch, "fixed_large", False)[0] == pytest.approx(1 - float(sch.betas[0]), rel=1e-10)
    # the posterior variance is smaller at every step, so the mode ends with too little variance
    assert rv.mode_ratio([1.0], sch, "fixed_small", False)[0] < 1 - float(sch.betas[0])


def test_kappa_is_the_kl_of_two_centred_normals():
    for rho in (0.5, 0.955, 1.0, 2.0):
        ref = 0.5 * (1 / rho - 1 + np.log(rho))
        assert rv.mode_kl(rho) == pytest.approx(ref) and rv.mode_kl(rho) >= 0
    with pytest.raises(ValueError, match="r"):
        rv.mode_ratio([0.0], NoiseSchedule(10))


def test_the_study_grows_with_the_grid_under_beta_tilde_and_not_under_beta_t():
    laws = {k: TARGETS[k] for k in ("matched", "prior")}
    st = rv.variance_study(laws, (8, 32, 128), steps=(100,))
    small, large = st["kl"]["matched", "fixed_small", False, 100], st["kl"]["matched", "fixed_large", False, 100]
    assert small[-1] > 4 * small[0] and large[-1] < 1.2 * large[0]
    # data law = noise law: every mode has r = 1; beta_t with last-step noise is exact on every grid
    assert np.all(np.abs(st["kl"]["prior", "fixed_large", True, 100]) < 1e-12)
    r, kappa = st["per_mode"]["fixed_small", False, 100, 128]
    assert len(r) == len(kappa) == 128
    with pytest.raises(ValueError, match="mean"):
        rv.variance_study({"hat mean": TARGETS["hat mean"]}, (8,))
