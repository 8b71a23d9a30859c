"""Exact laws of DDPM samplers whose denoiser is affine in x at every step (eps(x, t) = G_t x + c_t): the
exact Gaussian denoiser, the maps read off any affine model, and the propagated mean and covariance of the
sampler's output."""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
import torch

from ..diffusion import GaussianDenoiser, NoiseSchedule
from ..kernels import time_grid
from ..noise import GaussianNoise
from .laws import GPLaw


# --------------------------------------------------------------------------------------- exact affine laws
def exact_denoiser(law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule) -> Callable:
    """The exact eps-predictor of N(m, Sigma) data: E[eta | x_t] = b C S^{-1}(x_t - a m) (`GaussianDenoiser`,
    shifted by the mean), called as ``eps(x_t, t, cond)``."""
    t = time_grid(noise.t_p)
    den = GaussianDenoiser(law.cov_on(t), noise, schedule)
    m = torch.tensor(law.mean_on(t), dtype=torch.float64).view(1, -1, 1)

    def eps(x, steps, cond=None):
        a = schedule.alphas_cumprod[schedule.check_steps(steps)].sqrt().view(-1, 1, 1)
        return den((x.double() - a * m), steps).to(x.dtype)

    return eps


def exact_maps(law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule) -> tuple[torch.Tensor, torch.Tensor]:
    """(G, c) of `exact_denoiser` in closed form, for every step at once: G_t = b C S_t^{-1}, c_t = -G_t a m
    (what `affine_maps(exact_denoiser(...))` reads off, faster)."""
    grid = time_grid(noise.t_p)
    C = noise.cov.to(torch.float64)
    Sig = torch.tensor(law.cov_on(grid))
    m = torch.tensor(law.mean_on(grid))
    ab = schedule.alphas_cumprod
    S = ab[:, None, None] * Sig + (1 - ab)[:, None, None] * C
    G = (1 - ab).sqrt()[:, None, None] * torch.linalg.solve(S, C.expand_as(S)).transpose(1, 2)
    c = -(G @ m) * ab.sqrt()[:, None]
    return G, c


@torch.no_grad()
def affine_maps(eps_model: Callable, t_p: int, schedule: NoiseSchedule, chunk: int = 10,
                check: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """(G, c) with eps_model(x, t) = G[t] x + c[t] for every step t (float64, shapes (N, n, n) and (N, n)).

    Read off by evaluating the model at 0 and at the unit vectors (in float64 where the model allows it). With
    `check`, a random input must satisfy the affine form to 1e-5 relative, else ValueError (the model is not
    affine in x)."""
    n, N = int(t_p), schedule.num_train_timesteps
    X = torch.cat([torch.zeros(1, n), torch.eye(n)], 0).to(torch.float64)[..., None]  # (n+1, n, 1)
    G, c = torch.empty(N, n, n, dtype=torch.float64), torch.empty(N, n, dtype=torch.float64)
    for t0 in range(0, N, chunk):
        ts = list(range(t0, min(N, t0 + chunk)))
        xb = X.repeat(len(ts), 1, 1)
        tb = torch.tensor(ts).repeat_interleave(n + 1)
        out = eps_model(xb, tb, None).to(torch.float64).reshape(len(ts), n + 1, n)
        c[ts] = out[:, 0]
        G[ts] = (out[:, 1:] - out[:, :1]).transpose(1, 2)  # column j: the response to e_j
    if check:
        g = torch.Generator().manual_seed(0)
        x = torch.randn(4, n, 1, generator=g, dtype=torch.float64)
        t = torch.tensor([0, N // 3, 2 * N // 3, N - 1])
        got = eps_model(x, t, None).to(torch.float64)[..., 0]
        want = torch.einsum("bij,bj->bi", G[t], x[..., 0]) + c[t]
        err = float((got - want).abs().max() / want.abs().max().clamp_min(1e-12))
        if err > 1e-5:
            raise ValueError(f"the model is not affine in x (relative deviation {err:.2e}); its law is not Gaussian")
    return G, c


def sampler_law(G: torch.Tensor, c: torch.Tensor, noise: GaussianNoise, schedule: NoiseSchedule,
                reverse_noise: GaussianNoise | None = None, variance: str = "fixed_small",
                noise_at_last_step: bool = False) -> dict[str, torch.Tensor]:
    """Exact law of `ddpm_sample` driven by the affine predictor eps(x, t) = G[t] x + c[t], from x ~ N(0, C).

    Each step is x <- A_t x + u_t + sigma_t L z, A_t = c0 (I - b G)/a + c1 I, u_t = -c0 b c / a (c0, c1 the
    posterior coefficients, sigma_t^2 the reverse `variance`: beta_tilde_t for 'fixed_small', beta_t for
    'fixed_large'), so mean <- A mean + u, P <- A P A^T + sigma_t^2 C. Returns the output law ('mean', 'cov') and
    the law at the last noisy level 0, before the final denoising step ('mean0', 'cov0'). With c = 0 the covariance
    is `diffusion.exact_output_covariance('ddpm', ...)` (tested)."""
    Cn = noise.cov.to(torch.float64)
    Cr = Cn if reverse_noise is None else reverse_noise.cov.to(torch.float64)
    n = Cn.shape[0]
    I = torch.eye(n, dtype=torch.float64)
    ab = schedule.alphas_cumprod
    mean, P = torch.zeros(n, dtype=torch.float64), Cn.clone()
    sigma2 = schedule.reverse_variance(variance)
    out = {}
    for t in range(schedule.num_train_timesteps - 1, -1, -1):
        a, b = math.sqrt(float(ab[t])), math.sqrt(1 - float(ab[t]))
        c0, c1 = float(schedule.posterior_coef_x0[t]), float(schedule.posterior_coef_xt[t])
        A = c0 * (I - b * G[t]) / a + c1 * I
        mean = A @ mean - c0 * b / a * c[t]
        P = A @ P @ A.T + (float(sigma2[t]) * Cr if t > 0 or noise_at_last_step else 0.0)
        if t == 1:
            out["mean0"], out["cov0"] = mean.clone(), P.clone()
    out["mean"], out["cov"] = mean, 0.5 * (P + P.T)
    return out


def level_law(law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule, t: int) -> tuple[np.ndarray, np.ndarray]:
    """The forward (data) chain's law at step t: N(a m, a^2 Sigma + b^2 C), a^2 = abar_t."""
    grid = time_grid(noise.t_p)
    ab = float(schedule.alphas_cumprod[t])
    return math.sqrt(ab) * law.mean_on(grid), ab * law.cov_on(grid) + (1 - ab) * noise.cov.numpy()


