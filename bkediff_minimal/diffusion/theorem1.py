"""The closed forms behind Theorem 1 for Gaussian data: the excess and the irreducible Cameron-Martin loss of a
denoiser, and the KL / total-variation distances between the sampler's output law and the data law."""
from __future__ import annotations

import math

import torch

from ..spectra import gaussian_kl  # KL in closed form, one implementation for the library
from .gaussian import GaussianDenoiser
from .schedule import NoiseSchedule

__all__ = ["excess_cm_loss", "gaussian_kl", "gaussian_tv", "irreducible_cm_loss"]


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
