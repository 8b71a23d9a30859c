"""The discrete variance schedule of DDPM: betas, alphas, cumulative products, posterior coefficients, OU times.

Schedule: squaredcos_cap_v2 (Nichol & Dhariwal 2021) with 100 steps and betas clipped at 0.999, as diffusers'
DDPMScheduler used by Diffusion Policy (tests/test_diffusers_parity.py compares the two). Steps are 0-indexed,
t = 0..N-1, and abar_{-1} = 1. Continuous OU time s (dX = -X/2 ds + dW^C) relates to a step by abar_t = e^{-s_t},
i.e. s_t = -log abar_t.
"""
from __future__ import annotations

import math

import numpy as np
import torch

# The reverse variances of `NoiseSchedule.reverse_variance`, named as diffusers' DDPMScheduler names them.
REVERSE_VARIANCES = ("fixed_small", "fixed_large")


class NoiseSchedule:
    """Discrete variance schedule beta_0..beta_{N-1}, with alphas, cumulative products and OU times (float64).

    ``kind='squaredcos_cap_v2'``: abar(u) = cos^2((u + 0.008)/1.008 * pi/2), beta_i = min(1 - abar((i+1)/N) /
    abar(i/N), max_beta) (Nichol & Dhariwal 2021, eq. 17; diffusers' ``betas_for_alpha_bar``).
    ``kind='linear'``: beta linear from beta_start to beta_end (Ho et al. 2020).
    """

    def __init__(self, num_train_timesteps: int = 100, kind: str = "squaredcos_cap_v2", max_beta: float = 0.999,
                 beta_start: float = 1e-4, beta_end: float = 2e-2):
        if int(num_train_timesteps) != num_train_timesteps or num_train_timesteps < 2:
            raise ValueError(f"num_train_timesteps must be an integer >= 2, got {num_train_timesteps!r}")
        if not 0 < max_beta < 1:
            raise ValueError(f"max_beta must lie in (0, 1), got {max_beta!r}")
        N = int(num_train_timesteps)
        if kind == "squaredcos_cap_v2":
            f = lambda u: math.cos((u + 0.008) / 1.008 * math.pi / 2) ** 2
            betas = [min(1 - f((i + 1) / N) / f(i / N), max_beta) for i in range(N)]
        elif kind == "linear":
            betas = np.linspace(beta_start, beta_end, N)
        else:
            raise ValueError(f"kind must be 'squaredcos_cap_v2' or 'linear', got {kind!r}")
        self.kind, self.num_train_timesteps = kind, N
        self.betas = torch.tensor(np.asarray(betas), dtype=torch.float64)
        self.alphas = 1.0 - self.betas
        self.alphas_cumprod = torch.cumprod(self.alphas, 0)
        self.alphas_cumprod_prev = torch.cat([torch.ones(1, dtype=torch.float64), self.alphas_cumprod[:-1]])
        # posterior q(x_{t-1} | x_t, x_0) = N(coef_x0 x_0 + coef_xt x_t, beta_tilde C)
        self.posterior_variance = (1 - self.alphas_cumprod_prev) / (1 - self.alphas_cumprod) * self.betas
        self.posterior_coef_x0 = self.alphas_cumprod_prev.sqrt() * self.betas / (1 - self.alphas_cumprod)
        self.posterior_coef_xt = self.alphas.sqrt() * (1 - self.alphas_cumprod_prev) / (1 - self.alphas_cumprod)
        self.s = -torch.log(self.alphas_cumprod)  # OU time of each step: abar_t = exp(-s_t)

    def reverse_variance(self, kind: str = "fixed_small") -> torch.Tensor:
        """The variance of each reverse step, the two standard choices of DDPM (Ho et al. 2020, sec. 3.2):
        'fixed_small', the posterior variance beta_tilde_t (exact when x_0 is a point; diffusers' default) or
        'fixed_large', beta_t (exact for each mode whose data variance equals the noise's, x_0 ~ N(0, C))."""
        if kind not in REVERSE_VARIANCES:
            raise ValueError(f"variance must be one of {REVERSE_VARIANCES}, got {kind!r}")
        return self.posterior_variance if kind == "fixed_small" else self.betas

    def __len__(self) -> int:
        return self.num_train_timesteps

    def __repr__(self) -> str:
        return f"NoiseSchedule(kind={self.kind!r}, N={self.num_train_timesteps})"

    def check_steps(self, t: torch.Tensor, name: str = "t") -> torch.Tensor:
        t = torch.as_tensor(t)
        if t.dtype.is_floating_point:
            raise ValueError(f"{name} must be an integer tensor of step indices, got dtype {t.dtype}")
        if t.numel() and (int(t.min()) < 0 or int(t.max()) >= self.num_train_timesteps):
            raise ValueError(f"{name} must lie in [0, {self.num_train_timesteps - 1}], got range "
                             f"[{int(t.min())}, {int(t.max())}]")
        return t.long()

    def step_of_s(self, s: torch.Tensor) -> torch.Tensor:
        """Fractional step index of OU time s: piecewise-linear interpolation of the table (s_t, t).

        Differentiable in s (a.e.); outside [s_0, s_{N-1}] the end segments are extended linearly. This is the
        continuous-time interface used by the Kolmogorov residual: a network trained on integer steps is
        evaluated at fractional steps (its sinusoidal step embedding is smooth in t).
        """
        s = torch.as_tensor(s, dtype=torch.float64) if not torch.is_tensor(s) else s
        table = self.s.to(s.dtype if s.dtype.is_floating_point else torch.float64)
        i = torch.clamp(torch.searchsorted(table, s.detach().contiguous()) - 1, 0, len(table) - 2)
        s0, s1 = table[i], table[i + 1]
        return i.to(s.dtype) + (s - s0) / (s1 - s0)


def schedule_at(v: torch.Tensor, t: int | torch.Tensor, like: torch.Tensor) -> float | torch.Tensor:
    """schedule values at steps t, shaped to broadcast against a (B, t_p, d) tensor (a float for an int t)."""
    if isinstance(t, int):  # the samplers' path: one step for the whole batch
        return float(v[t])
    out = v.to(like.device)[t].to(like.dtype)
    return out.view(-1, *([1] * (like.ndim - 1)))

