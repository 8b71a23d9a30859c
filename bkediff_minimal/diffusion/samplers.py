"""Reverse samplers with colored noise: ancestral DDPM, DDIM (and its inference steps) and the paper's Algorithm 1.

The white-noise DDPM and DDIM steps match diffusers' ``DDPMScheduler`` / ``DDIMScheduler`` (epsilon prediction,
tests/test_diffusers_parity.py). An eps model is called as ``eps_model(x_t, t, cond)`` with a (B,) long tensor of
steps and returns the prediction of eta.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import torch

from ..noise import GaussianNoise
from .forward import posterior, predict_x0
from .schedule import NoiseSchedule

EpsModel = Callable[[torch.Tensor, torch.Tensor, "torch.Tensor | None"], torch.Tensor]
# x_0, or (x_0, chain) with ``return_chain``: {"x0_hat": (n, B, t_p, d), "x": (n + 1, B, t_p, d), "t": (n,)}
SamplerOutput = torch.Tensor | tuple[torch.Tensor, dict[str, torch.Tensor]]


def _steps(B: int, t: int, device) -> torch.Tensor:
    return torch.full((B,), int(t), dtype=torch.long, device=device)


def _clip(x0: torch.Tensor, clip_sample: float | None) -> torch.Tensor:
    return x0 if clip_sample is None else x0.clamp(-clip_sample, clip_sample)


def _start(shape, noise, generator, dtype, x_T):
    shape = tuple(shape)
    if len(shape) != 3:
        raise ValueError(f"shape must be (B, t_p, d), got {shape}")
    if x_T is not None:
        if tuple(x_T.shape) != shape:
            raise ValueError(f"x_T must have shape {shape}, got {tuple(x_T.shape)}")
        return x_T.to(dtype)
    return noise.sample(shape, generator=generator).to(dtype)


@torch.no_grad()
def ddpm_sample(eps_model: EpsModel, shape: Sequence[int], noise: GaussianNoise, schedule: NoiseSchedule,
                cond: torch.Tensor | None = None, generator: torch.Generator | None = None,
                clip_sample: float | None = None, reverse_noise: GaussianNoise | None = None,
                return_chain: bool = False, x_T: torch.Tensor | None = None,
                dtype: torch.dtype = torch.float32, variance: str = "fixed_small",
                noise_at_last_step: bool = False) -> SamplerOutput:
    """Ancestral DDPM sampling with colored noise: x_{t-1} = mu_tilde(x_t, x0_hat) + sigma_t L z.

    sigma_t^2 is `variance` (`NoiseSchedule.reverse_variance`): 'fixed_small', the posterior variance
    beta_tilde_t (diffusers' default), or 'fixed_large', beta_t. Starts at x_{N-1} ~ N(0, C) and runs all N steps
    (t = N-1..0); no noise is added at t = 0 unless `noise_at_last_step` (diffusers adds none). `reverse_noise`
    (default `noise`) is the reverse-time noise: substitution III is reverse_noise = noise. `clip_sample` clips
    x0_hat to [-c, c] (Diffusion Policy uses 1.0 on normalized actions). With ``return_chain`` also returns
    ``{'x0_hat': (N, B, t_p, d), 'x': (N+1, B, t_p, d), 't': (N,)}``: the predicted clean sample at each step (for
    the inter-step drift) and the states x_{N-1}, ..., x_0.
    """
    rev = noise if reverse_noise is None else reverse_noise
    sigma2 = schedule.reverse_variance(variance)  # checked before the chain starts
    x = _start(shape, noise, generator, dtype, x_T)
    B = x.shape[0]
    x0s, xs, ts = [], [x], []
    for t in range(schedule.num_train_timesteps - 1, -1, -1):
        tt = _steps(B, t, x.device)
        eps = eps_model(x, tt, cond).to(dtype)
        x0 = _clip(predict_x0(x, eps, t, schedule), clip_sample)
        mu, _ = posterior(x, x0, t, schedule)
        noisy = t > 0 or noise_at_last_step
        x = mu + float(sigma2[t]) ** 0.5 * rev.sample(x.shape, generator=generator).to(dtype) if noisy else mu
        x0s.append(x0), xs.append(x), ts.append(t)
    if return_chain:
        return x, {"x0_hat": torch.stack(x0s), "x": torch.stack(xs), "t": torch.tensor(ts)}
    return x


def ddim_timesteps(schedule: NoiseSchedule, num_inference_steps: int, spacing: str = "leading") -> list[int]:
    """Inference steps, as diffusers' ``timestep_spacing``.

    'leading' (diffusers' default, used by Diffusion Policy): t_k = k (N // n), k = n-1..0, e.g. 90, 80, ..., 0 for
    n = 10 -- the chain starts from N(0, C) at t = 90, where abar is not yet ~0 (a small mismatch).
    'trailing': t_k = round(N - k N / n) - 1, e.g. 99, 89, ..., 9: starts at the last training step.
    """
    n, N = int(num_inference_steps), schedule.num_train_timesteps
    if not 1 <= n <= N:
        raise ValueError(f"num_inference_steps must lie in [1, {N}], got {num_inference_steps!r}")
    if spacing == "leading":
        return [k * (N // n) for k in range(n - 1, -1, -1)]
    if spacing == "trailing":
        return [int(round(N - k * N / n)) - 1 for k in range(n)]
    raise ValueError(f"spacing must be 'leading' or 'trailing', got {spacing!r}")


@torch.no_grad()
def ddim_sample(eps_model: EpsModel, shape: Sequence[int], noise: GaussianNoise, schedule: NoiseSchedule,
                cond: torch.Tensor | None = None, num_inference_steps: int = 10, eta: float = 0.0,
                spacing: str = "leading", generator: torch.Generator | None = None,
                clip_sample: float | None = None, reverse_noise: GaussianNoise | None = None,
                return_chain: bool = False, x_T: torch.Tensor | None = None,
                dtype: torch.dtype = torch.float32) -> SamplerOutput:
    """DDIM (Song et al. 2021, eq. 12) with colored noise; eta = 0 is deterministic, eta = 1 matches DDPM's variance.

    x_prev = sqrt(abar_prev) x0_hat + sqrt(1 - abar_prev - sigma^2) eps_hat + sigma L z,
    sigma^2 = eta^2 (1 - abar_prev)/(1 - abar_t) (1 - abar_t/abar_prev); abar_prev = 1 after the last step.
    """
    if eta < 0:
        raise ValueError(f"eta must be >= 0, got {eta!r}")
    rev = noise if reverse_noise is None else reverse_noise
    x = _start(shape, noise, generator, dtype, x_T)
    B = x.shape[0]
    steps = ddim_timesteps(schedule, num_inference_steps, spacing)
    ab = schedule.alphas_cumprod
    x0s, xs = [], [x]
    for k, t in enumerate(steps):
        tt = _steps(B, t, x.device)
        eps = eps_model(x, tt, cond).to(dtype)
        x0 = _clip(predict_x0(x, eps, t, schedule), clip_sample)
        a_t = float(ab[t])
        a_prev = float(ab[steps[k + 1]]) if k + 1 < len(steps) else 1.0
        var = eta**2 * (1 - a_prev) / (1 - a_t) * (1 - a_t / a_prev)
        x = math.sqrt(a_prev) * x0 + math.sqrt(max(1 - a_prev - var, 0.0)) * eps
        if var > 0:
            x = x + math.sqrt(var) * rev.sample(x.shape, generator=generator).to(dtype)
        x0s.append(x0), xs.append(x)
    if return_chain:
        return x, {"x0_hat": torch.stack(x0s), "x": torch.stack(xs), "t": torch.tensor(steps)}
    return x


@torch.no_grad()
def algorithm1_sample(eps_model: EpsModel, shape: Sequence[int], noise: GaussianNoise, schedule: NoiseSchedule,
                      cond: torch.Tensor | None = None, generator: torch.Generator | None = None,
                      reverse_noise: GaussianNoise | None = None, return_chain: bool = False,
                      x_T: torch.Tensor | None = None, dtype: torch.dtype = torch.float32) -> SamplerOutput:
    """The paper's Algorithm 1 reverse update, as written (appendix 'Kolmogorov Generative Modeling'):

        X_{s-1} = (X_s - sqrt(1 - abar_s) eta_theta(X_s, s)) / sqrt(abar_{s-1}) + sqrt(1 - abar_{s-1}) zeta_s,

    zeta_s = L zeta' ~ N(0, C), for s = N-1..0 with abar_{-1} = 1. It is not the DDPM posterior: the first term
    divides by sqrt(abar_{s-1}) instead of sqrt(abar_s) and keeps none of x_s, and fresh noise of the full
    marginal size sqrt(1 - abar_{s-1}) is added each step. Implemented only for comparison.
    """
    rev = noise if reverse_noise is None else reverse_noise
    x = _start(shape, noise, generator, dtype, x_T)
    B = x.shape[0]
    ab, abp = schedule.alphas_cumprod, schedule.alphas_cumprod_prev
    x0s, xs = [], [x]
    for t in range(schedule.num_train_timesteps - 1, -1, -1):
        tt = _steps(B, t, x.device)
        eps = eps_model(x, tt, cond).to(dtype)
        x0s.append(predict_x0(x, eps, t, schedule))
        x = (x - math.sqrt(1 - float(ab[t])) * eps) / math.sqrt(float(abp[t]))
        if t > 0:
            x = x + math.sqrt(1 - float(abp[t])) * rev.sample(x.shape, generator=generator).to(dtype)
        xs.append(x)
    if return_chain:
        return x, {"x0_hat": torch.stack(x0s), "x": torch.stack(xs),
                   "t": torch.arange(schedule.num_train_timesteps - 1, -1, -1)}
    return x

