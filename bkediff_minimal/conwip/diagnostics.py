"""Why a Cameron-Martin-trained forecaster can sample badly: its noise-prediction error, mode by mode.

Write the noise in the eigenbasis of its covariance C = V diag(lambda) V^T (Mercer modes on the horizon grid,
largest first). The Cameron-Martin loss is sum_k (e_k)^2 / lambda_k with e = V^T (eta_theta - eta) (up to the
1/(t_p d) average): it weights every *whitened* mode equally, so the few smooth, energetic modes that carry most
of the noise's variance count no more than each rough mode with a tiny lambda_k. The sampler, however, turns the
prediction into x0_hat = (x_t - sqrt(1 - abar) eta_theta) / sqrt(abar), whose error is the *unwhitened* error
e_k scaled by sqrt((1 - abar) / abar): large in exactly the energetic modes at high noise. `mode_errors`
measures the relative error E[e_k^2] / E[(V^T eta)_k^2] per mode at chosen steps.
"""
from __future__ import annotations

import numpy as np
import torch

from ..diffusion import NoiseSchedule, ddim_sample, ddpm_sample, q_sample
from .forecast_eval import ClippedX0
from .forecasters import forecast_noise


@torch.no_grad()
def mode_errors(model, past_z: torch.Tensor, future_z: torch.Tensor, noise, schedule: NoiseSchedule, steps,
                seed: int = 0) -> np.ndarray:
    """Relative noise-prediction error per Mercer mode of C, (len(steps), t_p), modes sorted by lambda (desc)."""
    C = noise.cov.numpy()
    lam, V = np.linalg.eigh(C)
    V = torch.tensor(V[:, ::-1].copy(), dtype=torch.float32)
    gen = torch.Generator().manual_seed(seed)
    out = []
    for t in steps:
        tt = torch.full((len(past_z),), int(t))
        x_t, eta = q_sample(future_z, tt, noise, schedule, generator=gen)
        e = model(x_t, tt, past_z.flatten(1)) - eta
        err, ref = V.T @ e, V.T @ eta
        out.append((err.pow(2).mean((0, 2)) / ref.pow(2).mean((0, 2))).numpy())
    return np.array(out)


def x0_amplification(schedule: NoiseSchedule) -> np.ndarray:
    """sqrt((1 - abar_t) / abar_t) per step: the factor by which x0_hat = (x_t - sqrt(1 - abar_t) eta_hat) /
    sqrt(abar_t) multiplies an error of the predicted noise (about 2000 at the last step of the squared-cosine
    schedule with 100 steps, where beta is capped at 0.999 and abar ~ 2e-7)."""
    ab = schedule.alphas_cumprod.double().numpy()
    return np.sqrt((1 - ab) / ab)


@torch.no_grad()
def chain_errors(model, past_z: torch.Tensor, future_jobs: np.ndarray, splits, cfg, sampler: str = "ddpm",
                 n_samples: int = 4, clip=None, seed: int = 0) -> dict:
    """Per step of the reverse chain: the RMSE (jobs) of the x0 estimate against the true future, and the fraction
    of the chain's state x_t, mapped back to jobs, outside the physical range [0, WIP cap] (+- half a job).

    `past_z` (B, past, d), `future_jobs` (B, H, d); each window gets `n_samples` chains. `clip` as in
    `forecast_eval.sample_paths`. Returns ``{'t', 'x0_rmse', 'outside', 'final_rmse'}`` (final: of the paths)."""
    noise, schedule = forecast_noise(cfg), NoiseSchedule(cfg.diffusion_steps)
    m = model if clip is None else ClippedX0(model, schedule, *clip)
    cond = past_z.flatten(1).repeat_interleave(n_samples, 0)
    truth = np.repeat(future_jobs, n_samples, 0)
    gen = torch.Generator().manual_seed(seed)
    shape = (len(cond), cfg.horizon, past_z.shape[-1])
    if sampler == "ddpm":
        x, ch = ddpm_sample(m, shape, noise, schedule, cond=cond, generator=gen, return_chain=True)
    else:
        x, ch = ddim_sample(m, shape, noise, schedule, cond=cond, num_inference_steps=cfg.ddim_steps, eta=1.0,
                            generator=gen, return_chain=True)
    x0 = splits.denormalize(ch["x0_hat"].numpy())
    xs = splits.denormalize(ch["x"].numpy())[1:]  # the state after each step
    cap = cfg.line_config().wip_cap
    return {"t": ch["t"].numpy(), "x0_rmse": np.sqrt(((x0 - truth[None]) ** 2).mean((1, 2, 3))),
            "outside": ((xs < -0.5) | (xs > cap + 0.5)).mean((1, 2, 3)),
            "final_rmse": float(np.sqrt(((splits.denormalize(x.numpy()) - truth) ** 2).mean()))}
