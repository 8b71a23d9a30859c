"""The discrete Girsanov bound on KL(q_0 || p_0) of a DDPM chain with an affine denoiser, evaluated exactly
step by step (chapter 06, eq. kl_score_error), and the model's per-step losses."""
from __future__ import annotations

import math

import numpy as np
import torch

from ..diffusion import NoiseSchedule
from ..kernels import time_grid
from ..noise import GaussianNoise
from ..spectra import gaussian_kl
from .exact import level_law, sampler_law
from .laws import GPLaw


# ---------------------------------------------------------------------------------------- the Girsanov bound
def _step_terms(G, c, law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule) -> dict[str, torch.Tensor]:
    """For every step t at once (float64 torch, batched over t): the model's error e(x) = eps_theta - eps* =
    D x + delta against the exact denoiser, in closed form under the forward law x_t ~ N(a m, S_t):
    'err_cm' = E||C^{-1/2} e||^2, 'err_mse' = E||e||^2; the exact denoiser's (irreducible) losses 'irr_cm',
    'irr_mse'; and M_t = C^{-1/2} Cov(x_0 | x_t) C^{-1/2} ('M', for the discretization term)."""
    grid = time_grid(noise.t_p)
    f64 = torch.float64
    C, L = noise.cov.to(f64), noise.L64
    Sig, m = torch.tensor(law.cov_on(grid), dtype=f64), torch.tensor(law.mean_on(grid), dtype=f64)
    n = grid.size
    ab = schedule.alphas_cumprod.to(f64)
    a, b = ab.sqrt()[:, None, None], (1 - ab).sqrt()[:, None, None]
    S = a**2 * Sig + b**2 * C                                       # (N, n, n)
    SinvC = torch.linalg.solve(S, C.expand_as(S))
    Gs = b * SinvC.transpose(1, 2)                                  # exact gain b C S^{-1}
    D = G.to(f64) - Gs
    am = a[..., 0] * m                                              # (N, n)
    e_mean = torch.einsum("tij,tj->ti", D + Gs, am) + c.to(f64)     # E e = D a m + c + Gs a m
    DS = D @ S @ D.transpose(1, 2)
    Li = lambda X: torch.linalg.solve_triangular(L, X, upper=False)
    W = Li(Li(DS).transpose(1, 2))                                  # L^{-1} D S D^T L^{-T}
    z = Li(e_mean[..., None])[..., 0]
    tr = lambda X: torch.diagonal(X, dim1=-2, dim2=-1).sum(-1)
    V = Sig - a**2 * Sig @ torch.linalg.solve(S, Sig.expand_as(S))  # Cov(x_0 | x_t)
    M = Li(Li(0.5 * (V + V.transpose(1, 2))).transpose(1, 2))
    b2 = b[:, 0, 0] ** 2
    return {"err_cm": tr(W) + (z**2).sum(-1), "err_mse": tr(DS) + (e_mean**2).sum(-1),
            "irr_cm": n - b2 * tr(SinvC), "irr_mse": tr(C) - b2 * tr(C @ SinvC), "M": 0.5 * (M + M.transpose(1, 2)),
            "n": n}


def model_losses(G, c, law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule) -> dict[str, float]:
    """The training losses of the affine predictor (G, c) on data `law` in closed form, per entry, t uniform:
    'cm' = E||L^{-1}(eps_theta - eta)||^2 / n and 'mse' = E||eps_theta - eta||^2 / n, each split into the excess
    over the exact denoiser ('excess_cm', 'excess_mse') and the irreducible part ('irreducible_cm', ...)."""
    r = _step_terms(G, c, law, noise, schedule)
    f = lambda k: float(r[k].mean()) / r["n"]
    return {"cm": f("err_cm") + f("irr_cm"), "mse": f("err_mse") + f("irr_mse"), "excess_cm": f("err_cm"),
            "excess_mse": f("err_mse"), "irreducible_cm": f("irr_cm"), "irreducible_mse": f("irr_mse")}


def girsanov_bound(G, c, law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule,
                   level0: dict | None = None) -> dict:
    """Both sides of the discrete Girsanov bound at the last noisy level 0 (module docstring), in closed form.

    'prior' = KL(q_{N-1} || N(0, C)); 'disc' = sum_t D_t, D_t = [tr M - log det(I + M)] / 2 with
    M = (c0^2 / beta_tilde) C^{-1/2} Cov(x_0 | x_t) C^{-1/2}; 'score' = 1/2 sum_t w_t E||C^{-1/2}(eps_theta - eps*)||^2;
    'bound' their sum; 'lhs' = KL(q_0 || p_0) of the sampler's exact level-0 law (from `sampler_law`, or pass
    `level0`); 'pinsker' = sqrt(bound / 2) >= TV(q_0, p_0). Per-step arrays 'w', 'disc_t', 'score_t' (t = 0, the
    final denoising step, is not part of the bound: 0 there)."""
    N = schedule.num_train_timesteps
    r = _step_terms(G, c, law, noise, schedule)
    c0 = schedule.posterior_coef_x0[1:].to(torch.float64)
    bt = schedule.posterior_variance[1:].to(torch.float64)
    ev = torch.linalg.eigvalsh((c0**2 / bt)[:, None, None] * r["M"][1:]).clamp_min(0)
    disc_t = np.concatenate([[0.0], (0.5 * (ev - torch.log1p(ev)).sum(-1)).numpy()])
    w = np.concatenate([[0.0], (schedule.betas[1:] / (schedule.alphas[1:] * (1 - schedule.alphas_cumprod_prev[1:])))
                        .numpy()])
    score_t = 0.5 * w * np.concatenate([[0.0], r["err_cm"][1:].numpy()])
    mN, SN = level_law(law, noise, schedule, N - 1)
    prior = gaussian_kl(SN, noise.cov.numpy(), mN, None)
    if level0 is None:
        level0 = sampler_law(G, c, noise, schedule)
    m0, S0 = level_law(law, noise, schedule, 0)
    lhs = gaussian_kl(S0, level0["cov0"].numpy(), m0, level0["mean0"].numpy())
    bound = prior + disc_t.sum() + score_t.sum()
    return {"prior": float(prior), "disc": float(disc_t.sum()), "score": float(score_t.sum()), "bound": float(bound),
            "lhs": float(lhs), "pinsker": float(min(1.0, math.sqrt(bound / 2))), "w": w, "disc_t": disc_t,
            "score_t": score_t}


