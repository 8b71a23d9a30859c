"""Exact ground truth for Gaussian data: the exact denoisers (a Gaussian, a Gaussian mixture) and the exact
covariance of a sampler's output driven by the Gaussian one (every step is linear, P <- A P A^T + Q)."""
from __future__ import annotations

import math

import numpy as np
import torch

from ..noise import GaussianNoise
from .samplers import ddim_timesteps
from .schedule import NoiseSchedule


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
                            ddim_eta: float = 0.0, spacing: str = "leading", gain_scale: float = 1.0,
                            variance: str = "fixed_small", noise_at_last_step: bool = False) -> torch.Tensor:
    """Exact covariance of the sampler's output when driven by the (unperturbed) Gaussian denoiser.

    Every step is linear, x_prev = A x + w with w ~ N(0, Q), so P_prev = A P A^T + Q from P = Cn at the start.
    `method` in {'ddpm', 'ddim', 'algorithm1'}; no clipping. A second method (besides Monte Carlo) for the tests
    and the book's comparison of Algorithm 1 with the posterior. ``gain_scale`` != 1 drives the sampler with the
    linearly perturbed denoiser eta = gain_scale * eta_hat (its excess loss is `excess_cm_loss`). For 'ddpm',
    `variance` and `noise_at_last_step` are those of `samplers.ddpm_sample` (beta_tilde_t or beta_t per step).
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

    sigma2 = schedule.reverse_variance(variance)
    if method in ("ddpm", "algorithm1"):
        for t in range(schedule.num_train_timesteps - 1, -1, -1):
            G, a = gain(t), float(ab[t])
            a_prev = float(schedule.alphas_cumprod_prev[t])
            if method == "ddpm":
                X0 = (I - math.sqrt(1 - a) * G) / math.sqrt(a)
                A = float(schedule.posterior_coef_x0[t]) * X0 + float(schedule.posterior_coef_xt[t]) * I
                Q = float(sigma2[t]) * Cr if t > 0 or noise_at_last_step else 0 * Cr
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

