"""bkediff_minimal.measures: Feldman-Hájek quantities, OU transitions, Tweedie in modes, the Girsanov bound."""
import math

import numpy as np
import pytest
import torch

from bkediff_minimal import diffusion, kernels, measures, spectra
from bkediff_minimal.noise import ColoredNoise


def _spd(n, seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    return A @ A.T / n + 0.5 * np.eye(n)


def test_relative_eigenvalues_give_the_closed_form_kl():
    K0, K1 = _spd(7, 0), _spd(7, 1)
    m = np.random.default_rng(2).standard_normal(7)
    nu = measures.relative_covariance_eigenvalues(K0, K1)
    kl = measures.kl_from_relative_eigenvalues(nu, m @ np.linalg.solve(K1, m))
    assert kl == pytest.approx(spectra.gaussian_kl(K0, K1, m, None), rel=1e-10)
    assert np.allclose(np.sort(nu + 1), np.sort(np.linalg.eigvals(np.linalg.solve(K1, K0)).real), rtol=1e-10)
    with pytest.raises(ValueError):
        measures.kl_from_relative_eigenvalues([-1.5])


def test_rank_one_scaled_and_ou_kl_match_the_general_formula():
    t = kernels.time_grid(20)
    K = kernels.matern_gram(t, 1.5, 0.3)
    v = np.sin(np.pi * t)
    assert measures.rank_one_kl(v, K) == pytest.approx(spectra.gaussian_kl(K + np.outer(v, v), K), rel=1e-8)
    assert measures.scaled_kl(0.7, 20) == pytest.approx(spectra.gaussian_kl(0.7 * K, K), rel=1e-8)
    x, y, s = np.cos(3 * t), t**2, 0.4
    P = -math.expm1(-s) * K
    want = spectra.gaussian_kl(P, P, math.exp(-s / 2) * x, math.exp(-s / 2) * y)
    assert measures.ou_transition_kl(x, y, s, K) == pytest.approx(want, rel=1e-8)
    with pytest.raises(ValueError):
        measures.scaled_kl(0.0, 3)
    with pytest.raises(ValueError):
        measures.ou_transition_kl(x, y, 0.0, K)


def test_feldman_hajek_on_refining_grids():
    # a smooth rank-one change stays equivalent (KL converges), a step does not; rho C is singular for rho != 1
    sizes = [17, 33, 65, 129]
    smooth, step = [], []
    for n in sizes:
        t = kernels.time_grid(n)
        K = kernels.matern_gram(t, 1.5, 0.3)
        smooth.append(measures.rank_one_kl(0.8 * np.sin(np.pi * t), K))
        step.append(measures.rank_one_kl((t >= 0.5).astype(float), K))
    assert abs(smooth[-1] / smooth[-2] - 1) < 0.01
    assert spectra.growth_exponent(np.array(sizes[-3:]), np.array(step[-3:])) > 2.0
    assert measures.scaled_kl(1.1, 1000) / measures.scaled_kl(1.1, 10) == pytest.approx(100)


def test_tweedie_in_modes_is_the_library_denoiser():
    # data covariance diagonal in the eigenbasis of the noise Gram matrix: the grid denoiser is the mode formula
    n = 12
    nz = ColoredNoise(n, length_scale=0.3, dtype=torch.float64)
    mu, U = np.linalg.eigh(nz.cov.numpy())
    gamma = np.linspace(0.2, 1.5, n)
    Sigma = U @ np.diag(gamma) @ U.T
    den = diffusion.GaussianDenoiser(Sigma, nz, diffusion.NoiseSchedule(100), d=1)
    x = torch.randn(3, n, 1, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    s = 0.7
    got = den.eps_s(x, torch.full((3,), s, dtype=torch.float64))[..., 0].numpy()
    want = np.stack([U @ measures.tweedie_eta_modes(U.T @ xi[:, 0].numpy(), s, 0.0, gamma, mu) for xi in x])
    assert np.allclose(got, want, rtol=1e-8, atol=1e-10)


def test_exact_reverse_sde_returns_the_forward_marginal():
    lam = np.array([1.0, 0.3, 0.05, 1e-3])
    gamma = np.array([0.5, 0.6, 0.01, 2e-3])
    m = np.array([0.3, -0.2, 0.1, 0.0])
    M, V = measures.reverse_sde_moments(lam, gamma, m, S=8.0, s_min=1e-2)
    assert np.allclose(M, math.exp(-0.005) * m, rtol=1e-6, atol=1e-9)
    assert np.allclose(V, measures.forward_variance(1e-2, gamma, lam), rtol=1e-6)


def test_girsanov_bound_holds_and_is_exact_for_paths():
    lam = 1.0 / np.arange(1, 9) ** 4
    gamma = lam * np.linspace(0.5, 2.0, 8)
    r0 = measures.girsanov_bound_modes(lam, gamma, 0.1 * np.sqrt(lam), 0.0, 0.0, S=6.0, s_min=1e-2, prior_start=False)
    assert r0["bound"] == 0.0 and r0["kl"] < 1e-10
    r = measures.girsanov_bound_modes(lam, gamma, 0.1 * np.sqrt(lam), 0.05, 0.02 * np.sqrt(lam), S=6.0, s_min=1e-2)
    assert 0 < r["kl"] <= r["bound"] and r["prior"] > 0 and r["score"] > 0
    assert np.all(r["kl_k"] <= r["prior_k"] + r["score_k"] + 1e-12)  # per mode too (the modes are independent)
    assert r["pinsker"] == pytest.approx(math.sqrt(r["bound"] / 2))
    # data = prior: the gain error's score term is g^2 (S - s_min) / 2 per mode, linear in the number of modes
    r1 = measures.girsanov_bound_modes(lam, lam, None, 0.1, 0.0, S=6.0, s_min=1e-2, prior_start=False)
    assert r1["score"] == pytest.approx(8 * 0.5 * 0.01 * (6.0 - 1e-2), rel=1e-6)


def test_model_moments_match_a_simulation_of_the_model_sde():
    lam, gamma, m, g, b, S, s_min = np.array([0.5]), np.array([0.2]), np.array([0.4]), 0.2, 0.3, 4.0, 0.05
    r = measures.girsanov_bound_modes(lam, gamma, m, g, b, S=S, s_min=s_min)
    rng = np.random.default_rng(0)
    n_paths, n_steps = 40_000, 2_000
    y = rng.standard_normal(n_paths) * math.sqrt(lam[0])
    dtau = (S - s_min) / n_steps
    for j in range(n_steps):
        s = S - j * dtau
        sig = math.sqrt(-math.expm1(-s))
        eta = (1 + g) * measures.tweedie_eta_modes(y, s, m[0], gamma[0], lam[0]) + sig * b
        y = y + (y / 2 - eta / sig) * dtau + math.sqrt(lam[0] * dtau) * rng.standard_normal(n_paths)
    assert y.mean() == pytest.approx(r["model_mean_k"][0], abs=5 * y.std() / math.sqrt(n_paths) + 0.01)
    assert y.var() == pytest.approx(r["model_var_k"][0], rel=0.03)


def test_bhattacharyya_in_modes_matches_quadrature():
    from scipy import integrate, stats
    m0, v0, m1, v1 = 0.3, 0.5, -0.2, 1.7
    f = lambda x: math.sqrt(stats.norm.pdf(x, m0, math.sqrt(v0)) * stats.norm.pdf(x, m1, math.sqrt(v1)))
    want = integrate.quad(f, -30, 30, epsabs=1e-13)[0]
    assert float(measures.mode_bhattacharyya(m0, v0, m1, v1)) == pytest.approx(want, rel=1e-9)
    assert float(measures.mode_bhattacharyya(0.1, 0.4, 0.1, 0.4)) == pytest.approx(1.0)


def test_bad_input():
    with pytest.raises(ValueError):
        measures.mode_kl(0.0, -1.0, 0.0, 1.0)
    with pytest.raises(ValueError):
        measures.girsanov_bound_modes([1.0], [1.0], S=1.0, s_min=2.0)
