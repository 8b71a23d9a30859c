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

from ..diffusion import NoiseSchedule, q_sample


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
