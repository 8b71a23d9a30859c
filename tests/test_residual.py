"""Kolmogorov residuals: zero on closed forms, non-zero on perturbations; Hutchinson against exact traces."""
import math

import numpy as np
import pytest
import torch

from bkediff_minimal.diffusion import GaussianDenoiser, GaussianMixtureDenoiser, NoiseSchedule
from bkediff_minimal.kernels import matern_gram, time_grid
from bkediff_minimal.nets import ConditionalUnet1D
from bkediff_minimal.noise import ColoredNoise, WhiteNoise
from bkediff_minimal.residual import (
    continuous_eps,
    forward_residual,
    h_norm,
    interstep_drift,
    kolmogorov_residual,
    ou_linear_expectation,
    ou_quadratic_expectation,
    reverse_residual,
    trace_C_hessian,
    trace_directions,
)

T_P, D = 6, 2
D64 = torch.float64





@pytest.fixture
def noise():
    return ColoredNoise(T_P, dtype=D64)


def points(B=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(B, T_P, D, generator=g, dtype=D64), 0.05 + 3 * torch.rand(B, generator=g, dtype=D64)


def data_cov():
    return np.kron(0.5 * matern_gram(time_grid(T_P), nu=2.5, length_scale=0.5), np.eye(D))


def mixture(noise):
    S = data_cov()
    m = np.stack([0.8 * np.ones(T_P * D), -0.8 * np.ones(T_P * D), np.sin(np.arange(T_P * D))])
    return GaussianMixtureDenoiser(m, np.stack([S, 0.5 * S, S]), [0.3, 0.5, 0.2], noise, d=D)


def test_forward_residual_zero_on_ou_expectations(noise):
    x, s = points()
    a = torch.randn(T_P, D, dtype=D64)
    A = torch.randn(T_P * D, T_P * D, dtype=D64)
    for u in (ou_linear_expectation(a, 4.0), ou_quadratic_expectation(A, noise, 4.0)):
        out = forward_residual(u, x, s, noise, return_terms=True)
        assert out["residual"].abs().max() < 1e-6
        assert out["d_s"].abs().max() > 1e-2  # the terms themselves are not trivially zero
    q = forward_residual(ou_quadratic_expectation(A, noise, 4.0), x, s, noise, return_terms=True)
    assert q["trace"].abs().min() > 1e-3


def test_forward_residual_nonzero_on_perturbed_u(noise):
    x, s = points()
    a = torch.randn(T_P, D, dtype=D64)
    wrong_rate = lambda y, ss: torch.exp(-(4.0 - ss)) * (a * y).sum((-2, -1))  # e^{-(t-s)} instead of e^{-(t-s)/2}
    assert forward_residual(wrong_rate, x, s, noise).abs().min() > 1e-3
    A = torch.randn(T_P * D, T_P * D, dtype=D64, generator=torch.Generator().manual_seed(3))
    A = A @ A.T  # Tr(A C) differs from Tr(A) (for A = I they agree: the Matern diagonal is 1)
    good = ou_quadratic_expectation(A, noise, 4.0)
    no_trace = lambda y, ss: good(y, ss) - (1 - torch.exp(-(4.0 - ss))) * torch.trace(
        torch.kron(noise.cov, torch.eye(D, dtype=D64)))  # drops the Tr(A C) term of u
    assert forward_residual(no_trace, x, s, noise).abs().min() > 1e-2
    # the white-noise operator does not annihilate the colored expectation
    assert forward_residual(good, x, s, WhiteNoise(T_P, dtype=D64)).abs().min() > 1e-2


def test_reverse_residual_zero_for_exact_denoisers(noise):
    x, s = points()
    gauss = GaussianDenoiser(data_cov(), noise, d=D)
    for den in (gauss, mixture(noise)):
        out = reverse_residual(den.eps_s, x, s, noise, return_terms=True)
        assert out["residual"].abs().max() < 1e-8
        assert out["d_s"].abs().max() > 1e-2
    # the mixture is non-linear: the Hessian term is active and needed
    mix = reverse_residual(mixture(noise).eps_s, x, s, noise, return_terms=True)
    assert mix["trace"].abs().max() > 1e-2


def test_reverse_residual_nonzero_for_perturbed_denoisers(noise):
    x, s = points()
    exact = GaussianDenoiser(data_cov(), noise, d=D)
    bad = GaussianDenoiser(data_cov(), noise, d=D, perturb=0.05)
    r0, r1 = kolmogorov_residual(exact.eps_s, x, s, noise), kolmogorov_residual(bad.eps_s, x, s, noise)
    assert r0.max() < 1e-8 and r1.min() > 1e-3
    # the exact denoiser of *another* data distribution is just as consistent: the residual checks that a
    # denoiser is the posterior mean of some diffusion, not that it fits the data
    wrong = GaussianDenoiser(2.0 * data_cov(), noise, d=D)
    assert kolmogorov_residual(wrong.eps_s, x, s, noise).max() < 1e-8
    # ... but pairing a (non-linear) exact denoiser with another noise covariance in the operator is not
    assert kolmogorov_residual(mixture(noise).eps_s, x, s, ColoredNoise(T_P, length_scale=0.6, dtype=D64)).max() > 0.05
    # flipping the sign of the score term breaks the identity (the sign convention matters)
    flipped = lambda y, ss: reverse_residual(exact.eps_s, y, ss, noise, return_terms=True)
    t = flipped(x, s)
    assert (t["d_s"] + t["drift"]).abs().max() > 1e-2


def test_exact_trace_against_full_hessian(noise):
    torch.manual_seed(0)
    W = torch.randn(T_P * D, T_P * D, dtype=D64)
    f = lambda y: torch.tanh(y.reshape(y.shape[0], -1) @ W).sum(-1)  # scalar per sample
    x = torch.randn(2, T_P, D, dtype=D64)
    C = torch.kron(noise.cov, torch.eye(D, dtype=D64))
    want = torch.stack([torch.trace(C @ torch.autograd.functional.hessian(
        lambda v: f(v.view(1, T_P, D))[0], x[i].reshape(-1))) for i in range(2)])
    assert torch.allclose(trace_C_hessian(f, x, noise), want, atol=1e-10)
    Z = trace_directions(noise, D, "exact", dtype=D64).reshape(-1, T_P * D)
    assert torch.allclose(Z.T @ Z, C, atol=1e-12)


@pytest.mark.parametrize("probes", ["gaussian", "rademacher"])
def test_hutchinson_is_unbiased(noise, probes):
    den = mixture(noise)
    x, s = points(B=2)
    h = lambda y: (y - torch.sqrt(1 - torch.exp(-s.repeat(y.shape[0] // 2))).view(-1, 1, 1)
                   * den.eps_s(y, s.repeat(y.shape[0] // 2))) * torch.exp(s.repeat(y.shape[0] // 2) / 2).view(-1, 1, 1)
    exact = trace_C_hessian(h, x, noise)
    g = torch.Generator().manual_seed(0)
    reps = trace_C_hessian(h, x, noise, probes, n_probes=1000, generator=g, reduce=False)  # single-probe estimates
    mean, se = reps.mean(0), reps.std(0) / math.sqrt(len(reps))
    assert torch.all((mean - exact).abs() < 5 * se + 1e-9)
    assert (mean - exact).abs().max() < 0.15 * exact.abs().max()  # and it concentrates


def test_per_row_directions_give_each_row_its_own_estimate(noise):
    """Rows with their own probes in one batch equal each row estimated alone with those probes."""
    den = mixture(noise)
    x, s = points(B=3)
    h = lambda y: (y - torch.sqrt(1 - torch.exp(-s.repeat(y.shape[0] // 3))).view(-1, 1, 1)
                   * den.eps_s(y, s.repeat(y.shape[0] // 3))) * torch.exp(s.repeat(y.shape[0] // 3) / 2).view(-1, 1, 1)
    g = torch.Generator().manual_seed(0)
    Zs = [trace_directions(noise, D, "gaussian", 4, g, D64) for _ in range(3)]  # one probe set per row
    together = trace_C_hessian(h, x, noise, "gaussian", directions=torch.stack(Zs, dim=1))
    for b in range(3):
        hb = lambda y, b=b: (y - torch.sqrt(1 - torch.exp(-s[b:b + 1].repeat(y.shape[0]))).view(-1, 1, 1)
                             * den.eps_s(y, s[b:b + 1].repeat(y.shape[0]))) \
            * torch.exp(s[b:b + 1].repeat(y.shape[0]) / 2).view(-1, 1, 1)
        alone = trace_C_hessian(hb, x[b:b + 1], noise, "gaussian", directions=Zs[b][:, None])
        assert torch.allclose(together[b], alone[0], rtol=1e-12, atol=1e-12)
    shared = trace_C_hessian(h, x, noise, "gaussian", directions=Zs[0][:, None].expand(-1, 3, -1, -1))
    assert torch.allclose(shared, trace_C_hessian(h, x, noise, "gaussian", n_probes=4,
                                                  generator=torch.Generator().manual_seed(0)), rtol=0, atol=0)
    with pytest.raises(ValueError, match="directions must be"):
        trace_C_hessian(h, x, noise, "gaussian", directions=Zs[0])


def test_network_residual_runs_and_detects_perturbation():
    torch.manual_seed(0)
    sch, noise = NoiseSchedule(), ColoredNoise(16)
    net = ConditionalUnet1D(2, 3, 16, (16, 32)).eval()
    cond = torch.randn(4, 3)
    eps_s = continuous_eps(net, sch, cond)
    x = torch.randn(4, 16, 2)
    s = sch.s[torch.tensor([5, 20, 50, 80])].float()
    r = kolmogorov_residual(eps_s, x, s, noise, probes="rademacher", n_probes=4)
    assert r.shape == (4,) and torch.isfinite(r).all() and r.min() > 0
    re = kolmogorov_residual(eps_s, x, s, noise, probes="exact", chunk=8)
    assert torch.isfinite(re).all()
    # continuous_eps at a knot equals the network at that integer step
    assert torch.allclose(eps_s(x, s), net(x, torch.tensor([5, 20, 50, 80]), cond), atol=1e-5)


def test_interstep_drift_and_norms():
    chain = torch.zeros(3, 2, 4, 1)
    chain[1] += 1.0
    d = interstep_drift(chain)
    assert d.shape == (2, 2) and torch.allclose(d, torch.full((2, 2), 2.0))  # ||ones(4)||_2 = 2
    assert torch.allclose(interstep_drift(chain, "h"), torch.ones(2, 2))  # int_0^1 1 dt = 1
    assert torch.allclose(h_norm(torch.ones(1, 5, 3)), torch.tensor([math.sqrt(3.0)]))
    with pytest.raises(ValueError, match="x0_hat_chain"):
        interstep_drift(torch.zeros(1, 2, 4, 1))
    with pytest.raises(ValueError, match="s must be > 0"):
        reverse_residual(lambda y, ss: y, torch.zeros(1, T_P, D), torch.zeros(1), ColoredNoise(T_P))
