"""Chapter 06's machinery: the FNO on nested grids, exact laws of affine samplers, distances against Monte Carlo,
the Girsanov bound, the mixture denoiser, and the T7 rule at its thresholds."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import integrate, stats

from bkediff_minimal import claims, resolution as R
from bkediff_minimal.diffusion import GaussianDenoiser, NoiseSchedule, ddpm_sample, exact_output_covariance
from bkediff_minimal.kernels import time_grid
from bkediff_minimal.nets.fno import FNO1d, cosine_basis
from bkediff_minimal.spectra import gaussian_kl, shift_total_variation

SCH = NoiseSchedule(100)


def _randomized(net: FNO1d, seed: int = 0) -> FNO1d:
    """Non-trivial FiLM weights (they start at zero), float64."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.time[-1].parameters():
            p.copy_(0.1 * torch.randn(p.shape, generator=g))
    return net.double().eval()


# ----------------------------------------------------------------------------------------------------- the FNO
@pytest.mark.parametrize("activation", [None, "gelu"])
@pytest.mark.parametrize("mix", [False, True])
def test_fno_is_consistent_on_nested_grids(activation, mix):
    """The same smooth input on grids of 2^k + 1 points (each contains the previous): at the shared points the
    outputs differ by the trapezoid rule's error, O(h^2) -- a factor ~4 per refinement -- and by < 1e-3 between
    129 and 513 points (the stated tolerance, relative to the output's size)."""
    torch.manual_seed(0)
    net = _randomized(FNO1d(1, 8, 6, 2, activation=activation, mix_modes=mix))
    f = lambda t: np.sin(2 * np.pi * t) + 0.5 * np.cos(5 * t) + t**2
    sizes = [33, 65, 129, 257, 513]
    out = {}
    with torch.no_grad():
        for n in sizes:
            x = torch.tensor(f(time_grid(n))).view(1, n, 1)
            out[n] = net(x, torch.tensor([17]))[0, :, 0].numpy()
    ref = out[513]
    err = [np.abs(out[n] - ref[:: (513 - 1) // (n - 1)]).max() / np.abs(ref).max() for n in sizes[:-1]]
    assert err[2] < 1e-3
    ratios = np.array(err[:-1]) / np.array(err[1:])
    assert np.all(ratios > 3.0), ratios


def test_fno_accepts_any_grid_and_batches_independently():
    net = _randomized(FNO1d(1, 8, 6, 1, activation="gelu"))
    t = np.sort(np.concatenate([[0.0, 1.0], np.random.default_rng(0).uniform(0, 1, 60)]))
    x = torch.tensor(np.cos(3 * t)).view(1, -1, 1)
    y = net(x, torch.tensor([5]), grid=t)
    assert y.shape == (1, 62, 1) and torch.isfinite(y).all()
    xb = torch.randn(3, 20, 1, dtype=torch.float64)
    yb = net(xb, torch.tensor([1, 50, 99]))
    assert torch.allclose(yb[1], net(xb[1:2], torch.tensor([50]))[0])
    with pytest.raises(ValueError, match="from 0 to 1"):
        cosine_basis(np.linspace(0, 2, 9), 4)


def test_cosine_basis_is_orthonormal_by_quadrature():
    syn, ana = cosine_basis(time_grid(257), 8, dtype=torch.float64)
    gram = ana @ syn
    assert torch.allclose(gram, torch.eye(8, dtype=torch.float64), atol=1e-3)
    assert cosine_basis(time_grid(8), 8)[0].shape == (8, 7)  # the Nyquist mode is left out


# --------------------------------------------------------------------------------------------- exact laws
def test_sampler_law_matches_the_library_covariance_and_exact_maps():
    for kind in ("colored", "white"):
        nz = R.make_noise(kind, 12, torch.float64)
        law = R.TARGETS["matched"]
        den = GaussianDenoiser(law.cov_on(time_grid(12)), nz, SCH)
        G, c = R.affine_maps(den, 12, SCH)
        P = exact_output_covariance("ddpm", den, SCH)
        assert torch.allclose(R.sampler_law(G, c, nz, SCH)["cov"], P, atol=1e-12)
        Ge, ce = R.exact_maps(R.TARGETS["matched, sine mean"], nz, SCH)
        Ga, ca = R.affine_maps(R.exact_denoiser(R.TARGETS["matched, sine mean"], nz, SCH), 12, SCH)
        assert torch.allclose(Ge, Ga, atol=1e-10) and torch.allclose(ce, ca, atol=1e-10)


def test_affine_maps_refuses_a_nonlinear_model():
    net = _randomized(FNO1d(1, 4, 3, 1, activation="gelu"))
    with pytest.raises(ValueError, match="not affine"):
        R.affine_maps(net, 8, SCH)
    R.affine_maps(_randomized(FNO1d(1, 4, 3, 2, activation=None)), 8, SCH)  # affine: no error


@pytest.mark.parametrize("t_p", [4, 8])
def test_exact_denoiser_samples_have_the_closed_form_law_and_distance(t_p):
    """The exact denoiser's distance at each resolution matches the closed-form sampler error: DDPM samples have
    the mean and covariance of `sampler_law`, and the Monte Carlo KL(model || data) over the samples,
    E[log p_model - log p_data], agrees with the closed-form KL within 4 standard errors."""
    law = R.TARGETS["matched, sine mean"]
    nz = R.make_noise("colored", t_p, torch.float64)
    G, c = R.exact_maps(law, nz, SCH)
    lw = R.sampler_law(G, c, nz, SCH)
    n = 20000
    x = ddpm_sample(R.exact_denoiser(law, nz, SCH), (n, t_p, 1), nz, SCH,
                    generator=torch.Generator().manual_seed(t_p), dtype=torch.float64)[..., 0].numpy()
    mu, P = lw["mean"].numpy(), lw["cov"].numpy()
    se = np.sqrt(np.diag(P) / n)
    assert np.abs(x.mean(0) - mu).max() < 4.5 * se.max()
    assert np.abs(np.cov(x.T) - P).max() < 6 * np.sqrt(2 / n) * np.diag(P).max()
    grid = time_grid(t_p)
    m, S = law.mean_on(grid), law.cov_on(grid)
    lr = stats.multivariate_normal(mu, P).logpdf(x) - stats.multivariate_normal(m, S).logpdf(x)
    kl_closed = R.gaussian_distances(m, S, mu, P)["kl_md"]
    assert abs(lr.mean() - kl_closed) < 4 * lr.std() / math.sqrt(n) + 1e-4


# ---------------------------------------------------------------------------------------------- distances
def test_closed_form_kl_and_tv_against_monte_carlo_in_one_dimension():
    m0, s0, m1, s1 = 0.0, 1.0, 0.7, 1.6
    p, q = stats.norm(m0, s0), stats.norm(m1, s1)
    tv_exact = 0.5 * integrate.quad(lambda x: abs(p.pdf(x) - q.pdf(x)), -30, 30, limit=200)[0]
    d = R.gaussian_distances([m0], [[s0**2]], [m1], [[s1**2]], n_mc=200000, seed=1)
    x = p.rvs(200000, random_state=2)
    kl_mc = np.mean(p.logpdf(x) - q.logpdf(x))
    assert abs(d["kl_dm"] - kl_mc) < 0.01 and abs(d["kl_dm"] - gaussian_kl([[s0**2]], [[s1**2]], [m0], [m1])) < 1e-12
    assert abs(d["tv"] - tv_exact) < 4 * d["tv_se"]
    assert d["tv_low"] <= tv_exact <= d["tv_high"]
    bc = integrate.quad(lambda x: math.sqrt(p.pdf(x) * q.pdf(x)), -30, 30)[0]
    assert abs(d["h2"] - (1 - bc)) < 1e-8


def test_tv_of_a_shift_matches_the_closed_form():
    K = R.TARGETS["prior"].cov_on(time_grid(6))
    h = 0.3 * np.sin(np.pi * time_grid(6))
    tv, se = R.gaussian_tv_mc(np.zeros(6), K, h, K, n_mc=100000, seed=0)
    assert abs(tv - shift_total_variation(h, K)) < 4 * se


def test_energy_distance_is_zero_for_one_law_and_positive_for_two():
    law = R.TARGETS["matched"]
    x, y = law.sample(600, 16, seed=0), law.sample(600, 16, seed=1)
    e, se = R.energy_distance(x, y)
    assert abs(e) < 3 * se + 1e-3
    e2, se2 = R.energy_distance(x, R.TARGETS["prior"].sample(600, 16, seed=2))
    assert e2 > 5 * se2


# ------------------------------------------------------------------------------------- losses and the bound
def _perturbed(law, nz, scale=1.1, bias=0.02):
    G, c = R.exact_maps(law, nz, SCH)
    return scale * G, c + bias


def test_model_losses_match_monte_carlo():
    law, n = R.TARGETS["matched, sine mean"], 8
    nz = R.make_noise("colored", n, torch.float64)
    G, c = _perturbed(law, nz)
    closed = R.model_losses(G, c, law, nz, SCH)
    assert R.model_losses(*R.exact_maps(law, nz, SCH), law, nz, SCH)["excess_cm"] < 1e-12
    g = torch.Generator().manual_seed(0)
    B = 200000
    x0 = law.sample(B, n, seed=3).double()
    t = torch.randint(0, 100, (B,), generator=g)
    eta = nz.sample((B, n, 1), generator=g)
    ab = SCH.alphas_cumprod[t].view(-1, 1, 1)
    xt = ab.sqrt() * x0 + (1 - ab).sqrt() * eta
    pred = (torch.einsum("bij,bj->bi", G[t], xt[..., 0]) + c[t])[..., None]
    cm = (nz.whiten(pred - eta) ** 2).mean((-2, -1))
    assert abs(float(cm.mean()) - closed["cm"]) < 4 * float(cm.std()) / math.sqrt(B)


@pytest.mark.parametrize("name", ["matched", "matched, sine mean", "rougher"])
@pytest.mark.parametrize("kind", ["colored", "white"])
def test_girsanov_bound_holds_and_vanishes_where_it_should(name, kind):
    law = R.TARGETS[name]
    nz = R.make_noise(kind, 8, torch.float64)
    Ge, ce = R.exact_maps(law, nz, SCH)
    exact = R.girsanov_bound(Ge, ce, law, nz, SCH)
    assert exact["score"] < 1e-10 and exact["disc"] > 0 and exact["lhs"] <= exact["bound"]
    pert = R.girsanov_bound(*_perturbed(law, nz), law, nz, SCH)
    assert pert["score"] > 0 and pert["lhs"] <= pert["bound"] and pert["lhs"] > exact["lhs"]


def test_data_laws_equivalent_or_singular_as_the_grid_refines():
    sizes = [16, 64]
    kl = {name: [gaussian_kl(law.cov_on(time_grid(n)), R.make_noise("colored", n).cov.numpy(),
                             law.mean_on(time_grid(n)), None) for n in sizes] for name, law in R.TARGETS.items()}
    for name, law in R.TARGETS.items():
        equivalent, why = law.relation_to_noise()
        assert why
        if equivalent:
            assert kl[name][1] < 1.2 * kl[name][0] + 1e-9, name
        else:
            assert kl[name][1] > 1.3 * kl[name][0], name


def test_mixture_eps_matches_the_library_denoiser():
    mix = R.GPMixture()
    nz = R.make_noise("colored", 10, torch.float64)
    x = torch.randn(7, 10, 1, dtype=torch.float64)
    t = torch.tensor([0, 3, 3, 20, 50, 80, 99])
    assert torch.allclose(mix.eps(nz, SCH)(x, t), mix.denoiser(nz, SCH)(x, t), atol=1e-10)


def test_xi_output_is_the_colored_network_output():
    net = _randomized(FNO1d(1, 4, 3, 1, activation=None))
    model = R.XiOutput(net)
    x = torch.randn(2, 16, 1, dtype=torch.float64)
    t = torch.tensor([3, 40])
    nz = R.make_noise("colored", 16, torch.float64)
    assert torch.allclose(model(x, t), nz.color(net(x, t)))


def test_run_resolution_smoke():
    cfg = R.ResolutionConfig.for_profile("ci", sample_tps=(8, 16), steps=3, mixture_steps=3, mixture_samples=40,
                                         n_train=64, n_tv=200, arms=("white+MSE", "colored+CM"),
                                         ceiling_targets=("smoother",),
                                         per_resolution_arms=("colored+CM",))
    res = R.run_resolution(cfg)
    for key in ("exact/colored/tv", "train16/colored+CM/kl_dm", "atres/colored+CM/g_bound", "mix/exact/energy",
                "ceiling/smoother/white/kl_prior"):
        assert res[key].shape == (2,) and np.isfinite(res[key]).all(), key
    assert res["paths/train16/white+MSE@8"].shape == (cfg.n_paths, 8)


# ------------------------------------------------------------------------------------------------- T7 rule
def _t7(tv_exact_last=0.10, tv_model_last=0.60, se=0.01):
    return claims.decide("T7", t_p=[8, 128], tv_exact=[0.10, tv_exact_last], tv_exact_se=[se, se],
                         kl_exact=[0.01, 0.08], tv_model=[0.30, tv_model_last], tv_model_se=[se, se],
                         excess_model=[0.01, 0.01], exp_neg_half_T=5e-4)


# 2 s.e. of a rise of TV_exact: 2 hypot(0.01, 0.01) = 0.0283; of C1 = (TV - TV_exact) / 0.1: 0.400
@pytest.mark.parametrize("exact_last, model_last, status", [
    (0.128, 0.358, "reproduced"),       # TV_exact rises 0.028, C1 2.0 -> 2.3: both within 2 s.e.
    (0.100, 0.339, "reproduced"),       # C1 rises 0.39
    (0.100, 0.341, "partly"),           # C1 rises 0.41
    (0.1285, 0.3285, "partly"),         # TV_exact rises 0.0285, C1 flat
    (0.128, 0.600, "partly"),
    (0.200, 0.600, "not reproduced"),
])
def test_t7_thresholds(exact_last, model_last, status):
    d = _t7(exact_last, model_last)
    assert d.status == status
    assert "overloads T" in d.note and ("TV grows with the resolution" in d.note) == d.value["beta_tilde_exact_grows"]
    assert d.value["decided_by"] == "beta_tilde"


def test_t7_reads_both_reverse_variances_and_gives_the_theorem_the_better_one():
    both = dict(t_p=[8, 128], tv_exact=[0.10, 0.20], tv_exact_se=[0.01, 0.01], kl_exact=[0.01, 0.08],
                tv_model=[0.30, 0.60], tv_model_se=[0.01, 0.01], excess_model=[0.01, 0.01], exp_neg_half_T=5e-4)
    assert claims.decide("T7", **both).status == "not reproduced"
    # with beta_t the exact denoiser's TV is flat, the learned part still grows: partly, decided by beta_t
    d = claims.decide("T7", **both, tv_exact_large=[0.015, 0.016], tv_exact_large_se=[0.005, 0.005],
                      kl_exact_large=[7e-4, 7.6e-4], tv_model_large=[0.2, 0.5], tv_model_large_se=[0.01, 0.01])
    assert d.status == "partly" and d.value["decided_by"] == "beta"
    assert "cost of the posterior variance" in d.note and "reverse variance beta_t: exact TV 0.015" in d.measured
    # and if the learned part is flat too under beta_t, the theorem holds for that sampler
    d = claims.decide("T7", **both, tv_exact_large=[0.015, 0.016], tv_exact_large_se=[0.005, 0.005],
                      kl_exact_large=[7e-4, 7.6e-4], tv_model_large=[0.2, 0.21], tv_model_large_se=[0.01, 0.01])
    assert d.status == "reproduced"
