"""DDPM's reverse variance, mode by mode: which part of resolution independence the sampler gives.

DDPM has two standard reverse variances (Ho et al. 2020, sec. 3.2; `NoiseSchedule.reverse_variance`): the
posterior variance beta_tilde_t (diffusers' ``fixed_small``), exact when x_0 is a point, and beta_t
(``fixed_large``), exact when x_0 ~ N(0, C). With Gaussian data N(0, Sigma), noise N(0, C) and the exact
denoiser, every DDPM step is linear and, in the coordinates whitened by C and rotated to the eigenvectors of
C^{-1/2} Sigma C^{-1/2}, diagonal: each mode k runs the same scalar chain with data variance r_k (a generalized
eigenvalue of (Sigma, C)) and noise variance 1, independently of the others:

    P <- A_t^2 P + sigma_t^2,    A_t = c0_t (1 - b_t^2 / (a_t^2 r + b_t^2)) / a_t + c1_t,    P_{N-1} = 1,

(a_t^2 = abar_t, b_t^2 = 1 - abar_t, c0_t, c1_t the posterior coefficients, sigma_t^2 the reverse variance; no
noise at t = 0 unless asked). The output law of the mode is N(0, rho(r) r) and

    KL(data || output) = sum_k kappa(rho(r_k)),    kappa(rho) = (1/rho - 1 + log rho) / 2,

so the sampler's error on a grid is a sum over that grid's modes of a function of r_k alone. On a refining grid of
a law equivalent to the noise law almost every added mode has r_k -> 1, so whether the sum stays bounded is decided
by kappa(rho(1)): about 5.5e-4 per mode for DDPM-100 with beta_tilde_t (the sum grows linearly with the grid),
beta_0^2 / 4 with beta_t and no last-step noise, and exactly 0 with beta_t noise at every step (then rho(1) = 1:
the forward chain is stationary when the data law is the noise law, and beta_t is its exact reverse variance).
`mode_ratio` is the scalar recursion; `generalized_ratios` the r_k of a law on a grid; `exact_kl` the sum, checked
against the matrix recursion `resolution.sampler_law` (tests/test_reverse_variance.py).
"""
from __future__ import annotations

import numpy as np

from ..diffusion import REVERSE_VARIANCES, NoiseSchedule
from ..kernels import stable_cholesky, time_grid
from .laws import make_noise

# Every setting of the DDPM sampler's reverse noise: (variance, noise at the last step t = 0)
SETTINGS = tuple((v, last) for v in REVERSE_VARIANCES for last in (False, True))


def setting_name(variance: str, noise_at_last_step: bool) -> str:
    """'fixed_small' / 'fixed_large', with ' + last-step noise' where t = 0 is noisy too."""
    return variance + (" + last-step noise" if noise_at_last_step else "")


def mode_ratio(r, schedule: NoiseSchedule, variance: str = "fixed_small", noise_at_last_step: bool = False):
    """rho(r): the output variance over the data variance of a mode with data variance `r` (array, > 0) and noise
    variance 1, sampled by DDPM with the exact denoiser and reverse variance `variance` (module docstring)."""
    r = np.asarray(r, dtype=float)
    if np.any(~(r > 0)):
        raise ValueError("r (the data variance of a mode over the noise's) must be > 0 and finite")
    sigma2 = schedule.reverse_variance(variance).numpy()
    ab = schedule.alphas_cumprod.numpy()
    c0, c1 = schedule.posterior_coef_x0.numpy(), schedule.posterior_coef_xt.numpy()
    P = np.ones_like(r)
    for t in range(schedule.num_train_timesteps - 1, -1, -1):
        a2, b2 = ab[t], 1 - ab[t]
        A = c0[t] * (1 - b2 / (a2 * r + b2)) / np.sqrt(a2) + c1[t]
        P = A * A * P + (sigma2[t] if t > 0 or noise_at_last_step else 0.0)
    return P / r


def mode_kl(rho):
    """kappa(rho) = KL(N(0, 1) || N(0, rho)) = (1/rho - 1 + log rho) / 2: the KL of one mode (>= 0, 0 at rho = 1)."""
    rho = np.asarray(rho, dtype=float)
    return 0.5 * (1 / rho - 1 + np.log(rho))


def generalized_ratios(Sigma, C) -> np.ndarray:
    """The generalized eigenvalues r_k of (Sigma, C), ascending: the eigenvalues of L^{-1} Sigma L^{-T}, C = L L^T."""
    L, _ = stable_cholesky(np.asarray(C, float), name="C")
    Li = np.linalg.inv(L)
    R = Li @ np.asarray(Sigma, float) @ Li.T
    return np.linalg.eigvalsh(0.5 * (R + R.T))


def exact_kl(r, schedule: NoiseSchedule, variance: str = "fixed_small", noise_at_last_step: bool = False) -> dict:
    """KL(data || DDPM output) of a zero-mean Gaussian law with generalized eigenvalues `r`, the exact denoiser and
    the given reverse variance: 'kl' (the sum), 'per_mode' (kappa of each mode, in the order of `r`) and 'rho'."""
    rho = mode_ratio(r, schedule, variance, noise_at_last_step)
    per = mode_kl(rho)
    return {"kl": float(per.sum()), "per_mode": per, "rho": rho}


def variance_study(laws: dict, tps, steps=(25, 100, 400, 1000), kind: str = "colored") -> dict:
    """The exact denoiser's KL(data || DDPM output) for every reverse-variance setting (`SETTINGS`), every number
    of steps in `steps` (the squared-cosine schedule of that length) and every grid size in `tps`, for each
    zero-mean law of `laws` ({name: GPLaw}) under the arm's noise (`kind`). Returns
    ``{"kl": {(law, variance, last, N): array over tps}, "per_mode": {(variance, last, N, t_p): (r, kappa)} for
    the first law, "tps", "steps"}``. Closed form (one scalar recursion per mode), seconds in all."""
    import torch

    tps, steps = [int(n) for n in tps], [int(N) for N in steps]
    ratios = {}
    for name, law in laws.items():
        if law.mean != "zero":
            raise ValueError(f"law {name!r} has a mean ({law.mean!r}): the per-mode sum holds for zero-mean laws")
        for n in tps:
            C = make_noise(kind, n, torch.float64).cov.numpy()
            ratios[name, n] = generalized_ratios(law.cov_on(time_grid(n)), C)
    kl, per_mode = {}, {}
    first = next(iter(laws))
    for N in steps:
        sch = NoiseSchedule(N)
        for variance, last in SETTINGS:
            for name in laws:
                vals = []
                for n in tps:
                    res = exact_kl(ratios[name, n], sch, variance, last)
                    vals.append(res["kl"])
                    if name == first:
                        per_mode[variance, last, N, n] = (ratios[name, n], res["per_mode"])
                kl[name, variance, last, N] = np.asarray(vals)
    return {"kl": kl, "per_mode": per_mode, "tps": np.asarray(tps), "steps": steps}
