"""Schedule, forward marginal, colored posterior (vs brute-force conditioning) and samplers (vs closed forms)."""
import math

import numpy as np
import pytest
import torch

from bkediff_minimal.diffusion import (
    GaussianDenoiser,
    GaussianMixtureDenoiser,
    NoiseSchedule,
    algorithm1_sample,
    ddim_sample,
    ddim_timesteps,
    ddpm_sample,
    exact_output_covariance,
    full_covariance,
    posterior,
    predict_x0,
    q_sample,
)
from bkediff_minimal.kernels import matern_gram, time_grid
from bkediff_minimal.noise import ColoredNoise, WhiteNoise


def data_cov(t_p, d):
    return np.kron(0.5 * matern_gram(time_grid(t_p), nu=2.5, length_scale=0.5), np.eye(d))


def test_cosine_schedule_against_closed_form():
    sch = NoiseSchedule(100)
    f = lambda u: math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2
    # without clipping the product of (1 - beta) telescopes to f((t+1)/N) / f(0)
    unclipped = sch.betas < 0.999
    t = torch.arange(100)[unclipped]
    want = torch.tensor([f((i + 1) / 100) / f(0) for i in t.tolist()], dtype=torch.float64)
    assert torch.allclose(sch.alphas_cumprod[unclipped], want, rtol=1e-12)
    assert float(sch.betas.max()) == pytest.approx(0.999)
    assert torch.all(torch.diff(sch.alphas_cumprod) < 0)
    assert torch.allclose(torch.exp(-sch.s), sch.alphas_cumprod)
    # the continuous-time interface inverts s_t exactly at the knots
    assert torch.allclose(sch.step_of_s(sch.s), torch.arange(100, dtype=torch.float64), atol=1e-9)
    with pytest.raises(ValueError, match="num_train_timesteps"):
        NoiseSchedule(1)
    with pytest.raises(ValueError, match="kind"):
        NoiseSchedule(10, kind="sigmoid")


def test_q_sample_marginal_covariance():
    torch.manual_seed(0)
    noise, sch = ColoredNoise(6, dtype=torch.float64), NoiseSchedule()
    x0 = torch.randn(1, 6, 1, dtype=torch.float64).expand(40000, 6, 1)
    t = torch.full((40000,), 30, dtype=torch.long)
    xt, eta = q_sample(x0, t, noise, sch)
    ab = float(sch.alphas_cumprod[30])
    assert torch.allclose(xt.mean(0), math.sqrt(ab) * x0[0], atol=0.03)
    emp = torch.cov((xt - math.sqrt(ab) * x0)[..., 0].T)
    assert torch.allclose(emp, (1 - ab) * noise.cov, atol=0.03)
    with pytest.raises(ValueError, match="t must lie"):
        q_sample(x0[:2], torch.tensor([0, 100]), noise, sch)


def test_colored_posterior_equals_bruteforce_conditioning():
    """Joint Gaussian of (x_{t-1}, x_t) given x_0, conditioned on x_t with the generic formula."""
    t_p, d = 5, 2
    noise, sch = ColoredNoise(t_p, dtype=torch.float64), NoiseSchedule()
    C = full_covariance(noise, d).numpy()
    rng = np.random.default_rng(1)
    x0, xt = rng.normal(size=t_p * d), rng.normal(size=t_p * d)
    for t in (1, 17, 60, 99):
        a, ab, abp = float(sch.alphas[t]), float(sch.alphas_cumprod[t]), float(sch.alphas_cumprod_prev[t])
        beta = 1 - a
        # x_{t-1} = sqrt(abp) x0 + sqrt(1-abp) L xi ; x_t = sqrt(a) x_{t-1} + sqrt(beta) L z
        m1, m2 = math.sqrt(abp) * x0, math.sqrt(ab) * x0
        S11, S12, S22 = (1 - abp) * C, math.sqrt(a) * (1 - abp) * C, (a * (1 - abp) + beta) * C
        mean = m1 + S12 @ np.linalg.solve(S22, xt - m2)
        cov = S11 - S12 @ np.linalg.solve(S22, S12.T)
        mu, var = posterior(torch.tensor(xt).view(1, t_p, d), torch.tensor(x0).view(1, t_p, d),
                            torch.tensor([t]), sch)
        np.testing.assert_allclose(mu.reshape(-1).numpy(), mean, atol=1e-10)
        np.testing.assert_allclose(float(var) * C, cov, atol=1e-10)


def test_gaussian_denoiser_is_the_regression_of_eta_on_xt():
    """Least squares of eta on x_t from Monte Carlo recovers the closed-form gain b C (a^2 Sigma + b^2 C)^{-1}."""
    torch.manual_seed(0)
    t_p, d, n = 4, 2, 200_000
    noise, sch = ColoredNoise(t_p, dtype=torch.float64), NoiseSchedule()
    Sig = torch.tensor(data_cov(t_p, d))
    den = GaussianDenoiser(Sig, noise, sch, d=d)
    x0 = (torch.linalg.cholesky(Sig) @ torch.randn(n, t_p * d, 1, dtype=torch.float64))[..., 0].view(n, t_p, d)
    t = torch.full((n,), 40, dtype=torch.long)
    xt, eta = q_sample(x0, t, noise, sch)
    X, Y = xt.reshape(n, -1), eta.reshape(n, -1)
    G_ls = torch.linalg.lstsq(X, Y).solution.T
    G = den._gain(sch.alphas_cumprod[40].view(1))[0]
    assert torch.allclose(G_ls, G, atol=0.02)
    assert torch.allclose(den(xt[:3], t[:3]), (G @ X[:3].T).T.view(3, t_p, d))


@pytest.mark.parametrize("method", ["ddpm", "ddim", "algorithm1"])
def test_monte_carlo_sampler_matches_exact_covariance_recursion(method):
    """The samplers' code against the exact linear-Gaussian covariance recursion (two independent methods)."""
    torch.manual_seed(0)
    t_p, d, n = 4, 1, 10_000
    noise, sch = ColoredNoise(t_p), NoiseSchedule()
    den = GaussianDenoiser(data_cov(t_p, d), noise, sch, d=d)
    eps = lambda x, t, c: den(x.double(), t).float()
    run = {"ddpm": ddpm_sample, "ddim": ddim_sample, "algorithm1": algorithm1_sample}[method]
    x = run(eps, (n, t_p, d), noise, sch).double().reshape(n, -1)
    P = exact_output_covariance(method, den, sch)
    se = (torch.diagonal(P)[:, None] * torch.diagonal(P)[None, :] + P**2).sqrt() / math.sqrt(n)  # sd of cov entries
    assert torch.all((torch.cov(x.T) - P).abs() < 5 * se + 1e-3)
    assert torch.all(x.mean(0).abs() < 5 * torch.diagonal(P).sqrt() / math.sqrt(n))


def test_exact_samplers_reproduce_the_data_covariance():
    """With the exact denoiser DDPM and DDIM converge to the data covariance as steps grow; Algorithm 1 does not."""
    t_p, d = 6, 2
    noise = ColoredNoise(t_p)
    Sig = torch.tensor(data_cov(t_p, d))
    rel = lambda P: float(torch.linalg.matrix_norm(P - Sig) / torch.linalg.matrix_norm(Sig))
    s100, s1000 = NoiseSchedule(100), NoiseSchedule(1000)
    d100, d1000 = GaussianDenoiser(Sig, noise, s100, d=d), GaussianDenoiser(Sig, noise, s1000, d=d)
    assert rel(exact_output_covariance("ddpm", d100, s100)) < 0.08
    assert rel(exact_output_covariance("ddpm", d1000, s1000)) < 0.01
    assert rel(exact_output_covariance("ddim", d100, s100, num_inference_steps=100)) < 0.04
    assert rel(exact_output_covariance("ddim", d1000, s1000, num_inference_steps=1000)) < 0.005
    assert rel(exact_output_covariance("ddim", d100, s100, num_inference_steps=100, ddim_eta=1.0)) < 0.08
    assert rel(exact_output_covariance("algorithm1", d1000, s1000)) > 0.2


def test_monte_carlo_ddpm_reproduces_data_covariance():
    """The brief's direct check: DDPM (100 steps) with the exact denoiser, Monte Carlo, against Sigma itself."""
    torch.manual_seed(1)
    t_p, n = 4, 10_000
    noise, sch = ColoredNoise(t_p), NoiseSchedule()
    Sig = torch.tensor(data_cov(t_p, 1))
    den = GaussianDenoiser(Sig, noise, sch, d=1)
    eps = lambda x, t, c: den(x.double(), t).float()
    for x in (ddpm_sample(eps, (n, t_p, 1), noise, sch),
              ddim_sample(eps, (n, t_p, 1), noise, sch, num_inference_steps=100)):
        emp = torch.cov(x.double().reshape(n, -1).T)
        assert float(torch.linalg.matrix_norm(emp - Sig) / torch.linalg.matrix_norm(Sig)) < 0.1


def test_chain_clipping_and_white_noise():
    torch.manual_seed(0)
    noise, sch = WhiteNoise(8), NoiseSchedule()
    eps = lambda x, t, c: 0.1 * torch.ones_like(x)
    x, chain = ddpm_sample(eps, (3, 8, 2), noise, sch, clip_sample=1.0, return_chain=True)
    assert chain["x0_hat"].shape == (100, 3, 8, 2) and chain["x"].shape == (101, 3, 8, 2)
    assert chain["x0_hat"].abs().max() <= 1.0
    assert chain["t"][0] == 99 and chain["t"][-1] == 0
    x, chain = ddim_sample(eps, (3, 8, 2), noise, sch, num_inference_steps=10, return_chain=True)
    assert chain["x0_hat"].shape == (10, 3, 8, 2)
    assert ddim_timesteps(sch, 10) == list(range(90, -1, -10))
    assert ddim_timesteps(sch, 10, "trailing") == list(range(99, 0, -10))
    # a deterministic DDIM step from x_T = 0 with eps = 0 stays at 0; predict_x0 inverts q_sample
    z = torch.zeros(2, 8, 2)
    assert ddim_sample(lambda x, t, c: torch.zeros_like(x), (2, 8, 2), noise, sch, x_T=z).abs().max() == 0
    x0 = torch.randn(2, 8, 2)
    tt = torch.tensor([5, 70])
    xt, e = q_sample(x0, tt, noise, sch)
    assert torch.allclose(predict_x0(xt, e, tt, sch), x0, atol=1e-4)
    with pytest.raises(ValueError, match="shape"):
        ddpm_sample(eps, (8, 2), noise, sch)
    with pytest.raises(ValueError, match="num_inference_steps"):
        ddim_timesteps(sch, 0)


def test_mixture_denoiser_reduces_to_gaussian():
    t_p, d = 4, 2
    noise, sch = ColoredNoise(t_p, dtype=torch.float64), NoiseSchedule()
    Sig = data_cov(t_p, d)
    g = GaussianDenoiser(Sig, noise, sch, d=d)
    m = GaussianMixtureDenoiser(np.zeros((2, 8)), np.stack([Sig, Sig]), [0.3, 0.7], noise, sch, d=d)
    x = torch.randn(5, t_p, d, dtype=torch.float64)
    t = torch.tensor([0, 10, 50, 90, 99])
    assert torch.allclose(g(x, t), m(x, t), atol=1e-10)


@pytest.mark.parametrize("variance, last", [("fixed_large", False), ("fixed_large", True), ("fixed_small", True)])
def test_monte_carlo_ddpm_matches_the_exact_recursion_for_each_reverse_variance(variance, last):
    torch.manual_seed(1)
    t_p, d, n = 4, 1, 10_000
    noise, sch = ColoredNoise(t_p), NoiseSchedule()
    den = GaussianDenoiser(data_cov(t_p, d), noise, sch, d=d)
    eps = lambda x, t, c: den(x.double(), t).float()
    x = ddpm_sample(eps, (n, t_p, d), noise, sch, variance=variance, noise_at_last_step=last).double().reshape(n, -1)
    P = exact_output_covariance("ddpm", den, sch, variance=variance, noise_at_last_step=last)
    se = (torch.diagonal(P)[:, None] * torch.diagonal(P)[None, :] + P**2).sqrt() / math.sqrt(n)
    assert torch.all((torch.cov(x.T) - P).abs() < 5 * se + 1e-3)


def test_beta_t_is_the_exact_reverse_variance_when_the_data_law_is_the_noise_law():
    """x_0 ~ N(0, C): the forward chain is stationary and its reverse step is N(sqrt(alpha_t) x_t, beta_t C), so
    DDPM with the exact denoiser and beta_t (noise at every step, the last included) returns C exactly; the
    posterior variance beta_tilde_t < beta_t returns too little variance, at every number of steps."""
    t_p = 8
    noise = ColoredNoise(t_p)
    C = full_covariance(noise, 1)
    for N in (25, 100, 400):
        sch = NoiseSchedule(N)
        den = GaussianDenoiser(C, noise, sch, d=1)
        large = exact_output_covariance("ddpm", den, sch, variance="fixed_large", noise_at_last_step=True)
        assert torch.allclose(large, C, rtol=0, atol=1e-10 * float(C.abs().max()))
        small = exact_output_covariance("ddpm", den, sch)
        assert float(torch.trace(small)) < 0.99 * float(torch.trace(C))
    with pytest.raises(ValueError, match="variance"):
        ddpm_sample(lambda x, t, c: x, (1, t_p, 1), noise, NoiseSchedule(10), variance="bogus")
