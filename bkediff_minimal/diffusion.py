"""DDPM with colored noise: schedule, forward marginal, posterior, and the DDPM / DDIM / Algorithm-1 samplers.

Conventions (docs/DESIGN.md, "Mathematical conventions"). A clean chunk x_0 of shape (B, t_p, d) is noised by

    x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eta,       eta = L xi ~ N(0, C),  C = K (x) I_d      (forward marginal)

which is the marginal of the chain x_t = sqrt(alpha_t) x_{t-1} + sqrt(beta_t) L z_t (every increment has
covariance proportional to C). Conditioning two Gaussians with covariances proportional to the same C gives the
standard DDPM posterior (Ho et al. 2020, eq. 6-7) with L z in place of z:

    q(x_{t-1} | x_t, x_0) = N(mu_tilde, beta_tilde C),
    mu_tilde   = sqrt(abar_{t-1}) beta_t / (1 - abar_t) x_0 + sqrt(alpha_t) (1 - abar_{t-1}) / (1 - abar_t) x_t,
    beta_tilde = (1 - abar_{t-1}) / (1 - abar_t) beta_t.

Schedule: squaredcos_cap_v2 (Nichol & Dhariwal 2021) with 100 steps and betas clipped at 0.999, as diffusers'
DDPMScheduler used by Diffusion Policy; epsilon prediction. Steps are 0-indexed, t = 0..N-1, and abar_{-1} = 1.
Continuous OU time s (dX = -X/2 ds + dW^C) relates to a step by abar_t = e^{-s_t}, i.e. s_t = -log abar_t.

The paper's Algorithm 1 writes a different reverse update, x_{s-1} = (x_s - sqrt(1-abar_s) eta_theta) /
sqrt(abar_{s-1}) + sqrt(1 - abar_{s-1}) zeta_s; `algorithm1_sample` implements it as written so the book can
compare it with the posterior. `GaussianDenoiser` is the exact denoiser for Gaussian data (a closed form used as
the ground truth of the tests) and `exact_output_covariance` propagates a sampler's covariance exactly for it.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
import torch

from .noise import GaussianNoise

EpsModel = Callable[[torch.Tensor, torch.Tensor, "torch.Tensor | None"], torch.Tensor]


# ------------------------------------------------------------------------------------------------ schedule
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


def _bcast(v: torch.Tensor, t, like: torch.Tensor):
    """schedule values at steps t, shaped to broadcast against a (B, t_p, d) tensor (a float for an int t)."""
    if isinstance(t, int):  # the samplers' path: one step for the whole batch
        return float(v[t])
    out = v.to(like.device)[t].to(like.dtype)
    return out.view(-1, *([1] * (like.ndim - 1)))


# ------------------------------------------------------------------------------------------- forward
def q_sample(x0: torch.Tensor, t: torch.Tensor, noise: GaussianNoise, schedule: NoiseSchedule,
             eta: torch.Tensor | None = None, generator: torch.Generator | None = None):
    """Forward marginal x_t = sqrt(abar_t) x_0 + sqrt(1-abar_t) eta with eta ~ N(0, C) from `noise`.

    Returns ``(x_t, eta)``; pass `eta` to reuse a draw. `t` is a (B,) long tensor of step indices.
    """
    t = schedule.check_steps(t)
    if t.shape != (x0.shape[0],):
        raise ValueError(f"t must have shape (B={x0.shape[0]},), got {tuple(t.shape)}")
    if eta is None:
        eta = noise.sample(x0.shape, generator=generator).to(x0.dtype)
    ab = _bcast(schedule.alphas_cumprod, t, x0)
    return ab.sqrt() * x0 + (1 - ab).sqrt() * eta, eta


def predict_x0(x_t: torch.Tensor, eps: torch.Tensor, t: torch.Tensor, schedule: NoiseSchedule) -> torch.Tensor:
    """Clean-sample estimate x0_hat = (x_t - sqrt(1-abar_t) eps) / sqrt(abar_t) (inverse of the marginal)."""
    ab = _bcast(schedule.alphas_cumprod, t, x_t)
    return (x_t - (1 - ab) ** 0.5 * eps) / ab**0.5


def posterior(x_t: torch.Tensor, x0: torch.Tensor, t: torch.Tensor, schedule: NoiseSchedule):
    """Colored DDPM posterior q(x_{t-1} | x_t, x_0) = N(mu_tilde, beta_tilde C): returns (mu_tilde, beta_tilde).

    beta_tilde has shape (B, 1, 1); the covariance is beta_tilde times the noise covariance C.
    """
    t = t if isinstance(t, int) else schedule.check_steps(t)
    mu = _bcast(schedule.posterior_coef_x0, t, x_t) * x0 + _bcast(schedule.posterior_coef_xt, t, x_t) * x_t
    return mu, _bcast(schedule.posterior_variance, t, x_t)


# ------------------------------------------------------------------------------------------- samplers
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
def ddpm_sample(eps_model: EpsModel, shape, noise: GaussianNoise, schedule: NoiseSchedule, cond=None,
                generator: torch.Generator | None = None, clip_sample: float | None = None,
                reverse_noise: GaussianNoise | None = None, return_chain: bool = False,
                x_T: torch.Tensor | None = None, dtype: torch.dtype = torch.float32):
    """Ancestral DDPM sampling with colored noise: x_{t-1} = mu_tilde(x_t, x0_hat) + sqrt(beta_tilde) L z.

    Starts at x_{N-1} ~ N(0, C) and runs all N steps (t = N-1..0; no noise is added at t = 0). `reverse_noise`
    (default `noise`) is the reverse-time noise: substitution III is reverse_noise = noise. `clip_sample` clips
    x0_hat to [-c, c] (Diffusion Policy uses 1.0 on normalized actions). With ``return_chain`` also returns
    ``{'x0_hat': (N, B, t_p, d), 'x': (N+1, B, t_p, d), 't': (N,)}``: the predicted clean sample at each step (for
    the inter-step drift) and the states x_{N-1}, ..., x_0.
    """
    rev = noise if reverse_noise is None else reverse_noise
    x = _start(shape, noise, generator, dtype, x_T)
    B = x.shape[0]
    x0s, xs, ts = [], [x], []
    for t in range(schedule.num_train_timesteps - 1, -1, -1):
        tt = _steps(B, t, x.device)
        eps = eps_model(x, tt, cond).to(dtype)
        x0 = _clip(predict_x0(x, eps, t, schedule), clip_sample)
        mu, var = posterior(x, x0, t, schedule)
        x = mu + var**0.5 * rev.sample(x.shape, generator=generator).to(dtype) if t > 0 else mu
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
def ddim_sample(eps_model: EpsModel, shape, noise: GaussianNoise, schedule: NoiseSchedule, cond=None,
                num_inference_steps: int = 10, eta: float = 0.0, spacing: str = "leading",
                generator: torch.Generator | None = None,
                clip_sample: float | None = None, reverse_noise: GaussianNoise | None = None,
                return_chain: bool = False, x_T: torch.Tensor | None = None, dtype: torch.dtype = torch.float32):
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
def algorithm1_sample(eps_model: EpsModel, shape, noise: GaussianNoise, schedule: NoiseSchedule, cond=None,
                      generator: torch.Generator | None = None, reverse_noise: GaussianNoise | None = None,
                      return_chain: bool = False, x_T: torch.Tensor | None = None, dtype: torch.dtype = torch.float32):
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


# ------------------------------------------------------------------------------ Gaussian ground truth
def full_covariance(noise: GaussianNoise, d: int) -> torch.Tensor:
    """Covariance of a flattened (t_p, d) noise draw: C (x) I_d (row-major flattening, index i*d + j), float64."""
    return torch.kron(noise.cov, torch.eye(int(d), dtype=torch.float64))


class GaussianDenoiser:
    """The exact epsilon-predictor for Gaussian data x_0 ~ N(0, Sigma) (Sigma over the flattened (t_p, d) chunk).

    With x_t = a x_0 + b eta, a = sqrt(abar), b = sqrt(1 - abar), eta ~ N(0, Cn) independent of x_0, (x_t, eta)
    is jointly Gaussian with Cov(eta, x_t) = b Cn and Cov(x_t) = a^2 Sigma + b^2 Cn, so

        eta_hat(x_t) = E[eta | x_t] = b Cn (a^2 Sigma + b^2 Cn)^{-1} x_t,

    the minimiser of both the MSE and the Cameron-Martin loss. Call it as ``eps_model(x_t, t, cond)`` (integer
    steps) or ``eps_s(x, s)`` (continuous OU time, abar = e^{-s}); `posterior_mean(x, s)` = E[x_0 | x_s = x].
    ``perturb`` adds eps_perturb(x) = perturb * tanh(x) (a smooth non-linear error) for negative controls.
    """

    def __init__(self, data_cov, noise: GaussianNoise, schedule: NoiseSchedule | None = None, d: int = 1,
                 perturb: float = 0.0):
        self.Sigma = torch.as_tensor(np.asarray(data_cov), dtype=torch.float64)
        self.t_p, self.d = noise.t_p, int(d)
        n = self.t_p * self.d
        if self.Sigma.shape != (n, n):
            raise ValueError(f"data_cov must be ({n}, {n}) for t_p={self.t_p}, d={self.d}; "
                             f"got {tuple(self.Sigma.shape)}")
        self.Cn = full_covariance(noise, self.d)
        self.schedule, self.perturb = schedule, float(perturb)

    def _gain(self, abar: torch.Tensor) -> torch.Tensor:
        """(B, n, n) matrices b Cn (a^2 Sigma + b^2 Cn)^{-1}, for abar of shape (B,)."""
        abar = abar.to(torch.float64)
        S = abar[:, None, None] * self.Sigma + (1 - abar)[:, None, None] * self.Cn
        # Cn S^{-1} = (S^{-1} Cn)^T since both are symmetric
        G = torch.linalg.solve(S, self.Cn.expand_as(S)).transpose(1, 2)
        return (1 - abar).sqrt()[:, None, None] * G

    def eps_s(self, x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """eta_hat at OU time s (B,) (differentiable in x and s)."""
        B = x.shape[0]
        s = torch.as_tensor(s, dtype=torch.float64).expand(B) if not torch.is_tensor(s) or s.ndim == 0 else s
        xf = x.reshape(B, -1).to(torch.float64)
        out = (self._gain(torch.exp(-s.to(torch.float64))) @ xf[..., None])[..., 0]
        if self.perturb:
            out = out + self.perturb * torch.tanh(xf)
        return out.reshape(x.shape).to(x.dtype)

    def __call__(self, x_t: torch.Tensor, t: torch.Tensor, cond=None) -> torch.Tensor:
        if self.schedule is None:
            raise ValueError("GaussianDenoiser needs a schedule to be called with integer steps")
        t = self.schedule.check_steps(t)
        # samplers call with one step for the whole batch: one gain per distinct step, not per sample
        steps, inv = torch.unique(t, return_inverse=True)
        G = self._gain(self.schedule.alphas_cumprod[steps])[inv]
        xf = x_t.reshape(x_t.shape[0], -1).to(torch.float64)
        out = (G @ xf[..., None])[..., 0]
        if self.perturb:
            out = out + self.perturb * torch.tanh(xf)
        return out.reshape(x_t.shape).to(x_t.dtype)

    def posterior_mean(self, x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """h(x, s) = E[x_0 | x_s = x] = (x - sqrt(1-e^{-s}) eta_hat) / e^{-s/2} (Tweedie)."""
        s = torch.as_tensor(s, dtype=x.dtype).expand(x.shape[0])
        b = torch.sqrt(1 - torch.exp(-s)).view(-1, 1, 1)
        return (x - b * self.eps_s(x, s)) / torch.exp(-s / 2).view(-1, 1, 1)


class GaussianMixtureDenoiser:
    """The exact epsilon-predictor for a Gaussian mixture x_0 ~ sum_k pi_k N(m_k, Sigma_k) (flattened chunks).

    Given component k, x_t ~ N(a m_k, S_k), S_k = a^2 Sigma_k + b^2 Cn, and E[eta | x_t, k] = b Cn S_k^{-1}
    (x_t - a m_k); the responsibilities r_k(x_t) ∝ pi_k N(x_t; a m_k, S_k) mix them:
    eta_hat = sum_k r_k E[eta | x_t, k]. Non-linear in x (unlike the single Gaussian), so it exercises every term
    of the Kolmogorov residual, the Hessian trace included. Same call interface as `GaussianDenoiser`.
    """

    def __init__(self, means, covs, weights, noise: GaussianNoise, schedule: NoiseSchedule | None = None, d: int = 1):
        self.m = torch.as_tensor(np.asarray(means), dtype=torch.float64)
        self.Sig = torch.as_tensor(np.asarray(covs), dtype=torch.float64)
        w = torch.as_tensor(np.asarray(weights), dtype=torch.float64)
        self.t_p, self.d = noise.t_p, int(d)
        n = self.t_p * self.d
        K = self.m.shape[0]
        if self.m.shape != (K, n) or self.Sig.shape != (K, n, n) or w.shape != (K,):
            raise ValueError(f"means (K, {n}), covs (K, {n}, {n}) and weights (K,) expected; got "
                             f"{tuple(self.m.shape)}, {tuple(self.Sig.shape)}, {tuple(w.shape)}")
        if bool(torch.any(w <= 0)):
            raise ValueError("weights must be > 0")
        self.logw = torch.log(w / w.sum())
        self.Cn = full_covariance(noise, self.d)
        self.schedule = schedule

    def eps_s(self, x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        B = x.shape[0]
        s = torch.as_tensor(s, dtype=torch.float64).expand(B) if not torch.is_tensor(s) or s.ndim == 0 else s
        abar = torch.exp(-s.to(torch.float64))
        a, b = abar.sqrt(), (1 - abar).sqrt()
        xf = x.reshape(B, -1).to(torch.float64)
        S = abar[:, None, None, None] * self.Sig[None] + (1 - abar)[:, None, None, None] * self.Cn  # (B, K, n, n)
        r = xf[:, None, :] - a[:, None, None] * self.m[None]  # (B, K, n)
        Lc = torch.linalg.cholesky(S)
        wv = torch.cholesky_solve(r[..., None], Lc)[..., 0]  # S^{-1} r
        logdet = 2 * torch.log(torch.diagonal(Lc, dim1=-2, dim2=-1)).sum(-1)
        logp = self.logw[None] - 0.5 * (r * wv).sum(-1) - 0.5 * logdet
        resp = torch.softmax(logp, dim=-1)  # (B, K)
        eps_k = b[:, None, None] * (wv @ self.Cn)  # Cn symmetric: (Cn S^{-1} r)^T = r^T S^{-1} Cn
        return (resp[..., None] * eps_k).sum(1).reshape(x.shape).to(x.dtype)

    def __call__(self, x_t: torch.Tensor, t: torch.Tensor, cond=None) -> torch.Tensor:
        if self.schedule is None:
            raise ValueError("GaussianMixtureDenoiser needs a schedule to be called with integer steps")
        t = self.schedule.check_steps(t)
        return self.eps_s(x_t, self.schedule.s[t])


def exact_output_covariance(method: str, denoiser: GaussianDenoiser, schedule: NoiseSchedule,
                            reverse_noise: GaussianNoise | None = None, num_inference_steps: int = 10,
                            ddim_eta: float = 0.0, spacing: str = "leading", gain_scale: float = 1.0) -> torch.Tensor:
    """Exact covariance of the sampler's output when driven by the (unperturbed) Gaussian denoiser.

    Every step is linear, x_prev = A x + w with w ~ N(0, Q), so P_prev = A P A^T + Q from P = Cn at the start.
    `method` in {'ddpm', 'ddim', 'algorithm1'}; no clipping. A second method (besides Monte Carlo) for the tests
    and the book's comparison of Algorithm 1 with the posterior. ``gain_scale`` != 1 drives the sampler with the
    linearly perturbed denoiser eta = gain_scale * eta_hat (its excess loss is `excess_cm_loss`).
    """
    if denoiser.perturb:
        raise ValueError("exact_output_covariance needs an unperturbed (linear) GaussianDenoiser")
    Cn = denoiser.Cn
    Cr = Cn if reverse_noise is None else full_covariance(reverse_noise, denoiser.d)
    n = Cn.shape[0]
    I = torch.eye(n, dtype=torch.float64)
    ab = schedule.alphas_cumprod
    P = Cn.clone()

    def gain(t):  # eps_hat = G x at step t
        return gain_scale * denoiser._gain(ab[t].view(1))[0]

    if method in ("ddpm", "algorithm1"):
        for t in range(schedule.num_train_timesteps - 1, -1, -1):
            G, a = gain(t), float(ab[t])
            a_prev = float(schedule.alphas_cumprod_prev[t])
            if method == "ddpm":
                X0 = (I - math.sqrt(1 - a) * G) / math.sqrt(a)
                A = float(schedule.posterior_coef_x0[t]) * X0 + float(schedule.posterior_coef_xt[t]) * I
                Q = float(schedule.posterior_variance[t]) * Cr if t > 0 else 0 * Cr
            else:
                A = (I - math.sqrt(1 - a) * G) / math.sqrt(a_prev)
                Q = (1 - a_prev) * Cr if t > 0 else 0 * Cr
            P = A @ P @ A.T + Q
    elif method == "ddim":
        steps = ddim_timesteps(schedule, num_inference_steps, spacing)
        for k, t in enumerate(steps):
            G, a = gain(t), float(ab[t])
            a_prev = float(ab[steps[k + 1]]) if k + 1 < len(steps) else 1.0
            var = ddim_eta**2 * (1 - a_prev) / (1 - a) * (1 - a / a_prev)
            X0 = (I - math.sqrt(1 - a) * G) / math.sqrt(a)
            A = math.sqrt(a_prev) * X0 + math.sqrt(max(1 - a_prev - var, 0.0)) * G
            P = A @ P @ A.T + var * Cr
    else:
        raise ValueError(f"method must be 'ddpm', 'ddim' or 'algorithm1', got {method!r}")
    return P


# ------------------------------------------------------------------------------------------- training
def train_denoiser(model: torch.nn.Module, data: torch.Tensor, noise: GaussianNoise, schedule: NoiseSchedule,
                   loss: str = "mse", alpha: float | None = None, steps: int = 1000, batch_size: int = 64,
                   lr: float = 1e-3, weight_decay: float = 1e-6, cond: torch.Tensor | None = None,
                   seed: int = 0, progress_desc: str | None = None) -> list[float]:
    """The training loop of the paper's Algorithm 1: x_t = sqrt(abar_t) x_0 + sqrt(1-abar_t) eta, eta from `noise`
    (substitution I), t uniform over the N steps, epsilon regression with `loss` in {'mse', 'cm', 'mixed'}
    (substitution II; `alpha` for 'mixed'). AdamW, constant learning rate. Returns the per-step training losses.
    """
    from .experiments.progress import progress
    from .losses import loss_by_name

    if data.ndim != 3 or data.shape[1] != noise.t_p:
        raise ValueError(f"data must have shape (n, t_p={noise.t_p}, d), got {tuple(data.shape)}")
    if int(steps) != steps or steps < 1 or int(batch_size) != batch_size or batch_size < 1:
        raise ValueError(f"steps and batch_size must be integers >= 1, got {steps!r}, {batch_size!r}")
    loss_fn = loss_by_name(loss, noise, alpha)
    g = torch.Generator().manual_seed(int(seed))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    model.train()
    history = []
    for _ in progress(range(int(steps)), desc=progress_desc or f"train ({loss}, {noise.name})"):
        idx = torch.randint(0, data.shape[0], (int(batch_size),), generator=g)
        x0 = data[idx]
        t = torch.randint(0, schedule.num_train_timesteps, (int(batch_size),), generator=g)
        xt, eta = q_sample(x0, t, noise, schedule, generator=g)
        pred = model(xt, t, None if cond is None else cond[idx])
        value = loss_fn(pred, eta)
        opt.zero_grad(set_to_none=True)
        value.backward()
        opt.step()
        history.append(value.item())
    model.eval()
    return history


def excess_cm_loss(denoiser: GaussianDenoiser, schedule: NoiseSchedule, gain_scale: float) -> float:
    """Excess Cameron-Martin loss of the perturbed denoiser gain_scale * eta_hat over the exact one, t uniform.

    The CM loss of any predictor splits into E||L^{-1}(pred - eta_hat)||^2/n plus the irreducible
    E||L^{-1}(eta - eta_hat)||^2/n. For pred = c eta_hat, eta_hat = G x_t, x_t ~ N(0, S), G = b Cn S^{-1}:
    (c-1)^2 E||L^{-1} G x_t||^2 / n = (c-1)^2 b^2 Tr(S^{-1} Cn) / n (closed form), averaged over the N steps.
    """
    n = denoiser.Cn.shape[0]
    ab = schedule.alphas_cumprod
    S = ab[:, None, None] * denoiser.Sigma + (1 - ab)[:, None, None] * denoiser.Cn
    tr = torch.diagonal(torch.linalg.solve(S, denoiser.Cn.expand_as(S)), dim1=-2, dim2=-1).sum(-1)
    return float(((gain_scale - 1) ** 2 * (1 - ab) * tr / n).mean())


def irreducible_cm_loss(denoiser: GaussianDenoiser, schedule: NoiseSchedule) -> float:
    """Minimum of the CM loss (the exact denoiser's): E||L^{-1}(eta - eta_hat)||^2 / n, t uniform.

    Cov(eta | x_t) = Cn - b^2 Cn S^{-1} Cn, so the value is (n - b^2 Tr(S^{-1} Cn)) / n per step: positive, so the
    loss itself never reaches 0 (a bound in sqrt(L_CM) must use the excess loss).
    """
    n = denoiser.Cn.shape[0]
    ab = schedule.alphas_cumprod
    S = ab[:, None, None] * denoiser.Sigma + (1 - ab)[:, None, None] * denoiser.Cn
    tr = torch.diagonal(torch.linalg.solve(S, denoiser.Cn.expand_as(S)), dim1=-2, dim2=-1).sum(-1)
    return float(((n - (1 - ab) * tr) / n).mean())


def gaussian_kl(P: torch.Tensor, Q: torch.Tensor) -> float:
    """KL(N(0, P) || N(0, Q)) = (Tr(Q^{-1} P) - n + log det Q - log det P) / 2 (float64)."""
    P, Q = P.to(torch.float64), Q.to(torch.float64)
    n = P.shape[0]
    return float(0.5 * (torch.trace(torch.linalg.solve(Q, P)) - n + torch.logdet(Q) - torch.logdet(P)))


def gaussian_tv(P: torch.Tensor, Q: torch.Tensor, n_mc: int = 20000, seed: int = 0) -> tuple[float, float]:
    """Total variation between N(0, P) and N(0, Q) by Monte Carlo: TV = E_P[(1 - q/p)_+]. Returns (tv, std err)."""
    P, Q = P.to(torch.float64), Q.to(torch.float64)
    g = torch.Generator().manual_seed(int(seed))
    Lp = torch.linalg.cholesky(P)
    x = (Lp @ torch.randn(P.shape[0], int(n_mc), generator=g, dtype=torch.float64)).T
    def logpdf(C):
        Lc = torch.linalg.cholesky(C)
        z = torch.linalg.solve_triangular(Lc, x.T, upper=False)
        return -0.5 * (z**2).sum(0) - torch.log(torch.diagonal(Lc)).sum()
    v = torch.clamp(1 - torch.exp(logpdf(Q) - logpdf(P)), min=0)
    return float(v.mean()), float(v.std() / math.sqrt(int(n_mc)))
