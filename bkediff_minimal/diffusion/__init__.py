"""DDPM with colored noise, one concept per module: the schedule (`schedule`), the forward marginal and posterior
(`forward`), the DDPM / DDIM / Algorithm-1 samplers (`samplers`), the exact Gaussian denoisers and covariance
propagation (`gaussian`) and the closed forms of Theorem 1 (`theorem1`); every public name is importable from
`bkediff_minimal.diffusion`. The training loop is `bkediff_minimal.training`.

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

from .forward import posterior, predict_x0, q_sample
from .gaussian import GaussianDenoiser, GaussianMixtureDenoiser, exact_output_covariance, full_covariance
from .samplers import EpsModel, algorithm1_sample, ddim_sample, ddim_timesteps, ddpm_sample
from .schedule import REVERSE_VARIANCES, NoiseSchedule, schedule_at
from .theorem1 import excess_cm_loss, gaussian_kl, gaussian_tv, irreducible_cm_loss

__all__ = [
    "algorithm1_sample", "ddim_sample", "ddim_timesteps", "ddpm_sample", "EpsModel", "exact_output_covariance",
    "excess_cm_loss", "full_covariance", "gaussian_kl", "gaussian_tv", "GaussianDenoiser", "GaussianMixtureDenoiser",
    "irreducible_cm_loss", "NoiseSchedule", "posterior", "predict_x0", "q_sample", "REVERSE_VARIANCES", "schedule_at",
]
