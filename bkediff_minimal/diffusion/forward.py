"""The forward process of colored DDPM: the marginal q(x_t | x_0), its inverse and the posterior q(x_{t-1} | x_t, x_0).

A clean chunk x_0 of shape (B, t_p, d) is noised by x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eta, eta = L xi ~
N(0, C), C = K (x) I_d; the posterior is the standard DDPM one (Ho et al. 2020, eq. 6-7) with covariance
beta_tilde C (derivation in the package docstring, `bkediff_minimal.diffusion`).
"""
from __future__ import annotations

import torch

from ..noise import GaussianNoise
from .schedule import NoiseSchedule, schedule_at


def q_sample(x0: torch.Tensor, t: torch.Tensor, noise: GaussianNoise | None, schedule: NoiseSchedule,
             eta: torch.Tensor | None = None,
             generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Forward marginal x_t = sqrt(abar_t) x_0 + sqrt(1-abar_t) eta with eta ~ N(0, C) from `noise`.

    Returns ``(x_t, eta)``; pass `eta` to reuse a draw. `t` is a (B,) long tensor of step indices.
    """
    t = schedule.check_steps(t)
    if t.shape != (x0.shape[0],):
        raise ValueError(f"t must have shape (B={x0.shape[0]},), got {tuple(t.shape)}")
    if eta is None:
        eta = noise.sample(x0.shape, generator=generator).to(x0.dtype)
    ab = schedule_at(schedule.alphas_cumprod, t, x0)
    return ab.sqrt() * x0 + (1 - ab).sqrt() * eta, eta


def predict_x0(x_t: torch.Tensor, eps: torch.Tensor, t: torch.Tensor, schedule: NoiseSchedule) -> torch.Tensor:
    """Clean-sample estimate x0_hat = (x_t - sqrt(1-abar_t) eps) / sqrt(abar_t) (inverse of the marginal)."""
    ab = schedule_at(schedule.alphas_cumprod, t, x_t)
    return (x_t - (1 - ab) ** 0.5 * eps) / ab**0.5


def posterior(x_t: torch.Tensor, x0: torch.Tensor, t: int | torch.Tensor,
              schedule: NoiseSchedule) -> tuple[torch.Tensor, float | torch.Tensor]:
    """Colored DDPM posterior q(x_{t-1} | x_t, x_0) = N(mu_tilde, beta_tilde C): returns (mu_tilde, beta_tilde).

    beta_tilde has shape (B, 1, 1); the covariance is beta_tilde times the noise covariance C.
    """
    t = t if isinstance(t, int) else schedule.check_steps(t)
    mu = schedule_at(schedule.posterior_coef_x0, t, x_t) * x0 + schedule_at(schedule.posterior_coef_xt, t, x_t) * x_t
    return mu, schedule_at(schedule.posterior_variance, t, x_t)

