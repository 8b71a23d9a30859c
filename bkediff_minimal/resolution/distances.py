"""Distances between Gaussian laws on a grid (closed-form KL and Hellinger affinity with its two-sided TV bounds,
Monte Carlo TV with its standard error), the energy distance in L^2[0, 1] by quadrature, and per-mode
statistics."""
from __future__ import annotations

import math

import numpy as np
import torch
from scipy.linalg import solve_triangular

from ..kernels import stable_cholesky, time_grid
from ..noise import GaussianNoise
from ..spectra import gaussian_kl, quadrature_weights


# ------------------------------------------------------------------------------------------------- distances
def _chol_logdet(S: np.ndarray, name: str) -> tuple[np.ndarray, float]:
    L, _ = stable_cholesky(S, name=name)
    return L, 2.0 * float(np.sum(np.log(np.diag(L))))


def gaussian_bhattacharyya(m0, S0, m1, S1) -> float:
    """Bhattacharyya coefficient BC = int sqrt(p0 p1) of two Gaussians (closed form):
    -log BC = (m1 - m0)^T Sbar^{-1} (m1 - m0) / 8 + [log det Sbar - (log det S0 + log det S1)/2] / 2,
    Sbar = (S0 + S1)/2. The squared Hellinger distance is 1 - BC."""
    m0, m1 = np.asarray(m0, float), np.asarray(m1, float)
    S0, S1 = np.asarray(S0, float), np.asarray(S1, float)
    Lb, ldb = _chol_logdet(0.5 * (S0 + S1), "(S0 + S1)/2")
    _, ld0 = _chol_logdet(S0, "S0")
    _, ld1 = _chol_logdet(S1, "S1")
    z = solve_triangular(Lb, m1 - m0, lower=True)
    return float(np.exp(-(z @ z / 8 + 0.5 * (ldb - 0.5 * (ld0 + ld1)))))


def gaussian_tv_mc(m0, S0, m1, S1, n_mc: int = 20000, seed: int = 0) -> tuple[float, float]:
    """TV(N(m0, S0), N(m1, S1)) = E_{x ~ p0}[(1 - p1(x)/p0(x))_+] by Monte Carlo: (estimate, standard error).
    (`diffusion.gaussian_tv` is the zero-mean case.)"""
    m0, m1 = np.asarray(m0, float), np.asarray(m1, float)
    L0, ld0 = _chol_logdet(np.asarray(S0, float), "S0")
    L1, ld1 = _chol_logdet(np.asarray(S1, float), "S1")
    z0 = np.random.default_rng(seed).standard_normal((m0.size, int(n_mc)))
    x = m0[:, None] + L0 @ z0
    z1 = solve_triangular(L1, x - m1[:, None], lower=True)
    log_ratio = -0.5 * (z1**2).sum(0) + 0.5 * (z0**2).sum(0) - 0.5 * (ld1 - ld0)
    v = np.clip(1 - np.exp(np.minimum(log_ratio, 50.0)), 0, None)
    return float(v.mean()), float(v.std(ddof=1) / math.sqrt(int(n_mc)))


def gaussian_distances(m0, S0, m1, S1, n_mc: int = 0, seed: int = 0) -> dict[str, float]:
    """Distances between N(m0, S0) (the data) and N(m1, S1) (a model): 'kl_dm' = KL(data || model) and 'kl_md',
    closed form; 'h2' = 1 - BC; TV bounds 'tv_low' = 1 - BC <= TV <= 'tv_high' = min(sqrt(1 - BC^2),
    sqrt(min KL / 2)) (Le Cam; Pinsker); with n_mc > 0 also 'tv' and 'tv_se' by Monte Carlo."""
    kl_dm = gaussian_kl(S0, S1, m0, m1)
    kl_md = gaussian_kl(S1, S0, m1, m0)
    bc = gaussian_bhattacharyya(m0, S0, m1, S1)
    out = {"kl_dm": kl_dm, "kl_md": kl_md, "h2": 1 - bc, "tv_low": 1 - bc,
           "tv_high": float(min(1.0, math.sqrt(max(0.0, 1 - bc**2)), math.sqrt(max(0.0, min(kl_dm, kl_md)) / 2)))}
    if n_mc:
        out["tv"], out["tv_se"] = gaussian_tv_mc(m0, S0, m1, S1, n_mc, seed)
    return out


def energy_distance(x, y, t=None, blocks: int = 5) -> tuple[float, float]:
    """Energy distance 2 E||X - Y|| - E||X - X'|| - E||Y - Y'|| in L^2[0, 1] (trapezoid weights of the grid `t`,
    default uniform on [0, 1]) from samples x (n, t_p[, 1]) and y (m, t_p[, 1]); U-statistics within samples.
    Returns (estimate, standard error), the error from `blocks` disjoint blocks (std / sqrt(blocks)); under equal
    laws the estimate is ~0 and this error is conservative. 0 iff the laws are equal (Székely & Rizzo 2013)."""
    x = torch.as_tensor(np.asarray(x), dtype=torch.float64).reshape(len(x), -1)
    y = torch.as_tensor(np.asarray(y), dtype=torch.float64).reshape(len(y), -1)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x and y must lie on the same grid, got {x.shape[1]} and {y.shape[1]} points")
    w = torch.as_tensor(quadrature_weights(time_grid(x.shape[1]) if t is None else t)).sqrt()
    x, y = x * w, y * w

    def est(a, b):
        dab = torch.cdist(a, b).mean()
        daa = torch.cdist(a, a).sum() / (len(a) * (len(a) - 1))
        dbb = torch.cdist(b, b).sum() / (len(b) * (len(b) - 1))
        return float(2 * dab - daa - dbb)

    full = est(x, y)
    k = int(blocks)
    xs, ys = torch.chunk(x, k), torch.chunk(y, k)
    parts = np.array([est(a, b) for a, b in zip(xs, ys)])
    return full, float(parts.std(ddof=1) / math.sqrt(k))


def cm_norm_per_entry(mean, cov, noise: GaussianNoise) -> float:
    """E||x||_C^2 / n = (tr(C^{-1} P) + mu^T C^{-1} mu) / n for x ~ N(mu, P): the discrete Cameron-Martin norm of
    the samples under the arm's noise C, per grid point."""
    L = noise.L64.numpy()
    P, mu = np.asarray(cov, float), np.asarray(mean, float)
    A = solve_triangular(L, P, lower=True)
    B = solve_triangular(L, A.T, lower=True)
    z = solve_triangular(L, mu, lower=True)
    return float((np.trace(B) + z @ z) / mu.size)


def mode_variances(cov, spectrum) -> np.ndarray:
    """Variance of a law with covariance `cov` (grid values) in each Mercer eigenfunction e_k of `spectrum`:
    <e_k, P e_k>_{L^2} = e_k^T W P W e_k (equals lambda_k for the spectrum's own covariance)."""
    B = spectrum.eigenfunctions * spectrum.weights[:, None]
    return np.einsum("ik,ij,jk->k", B, np.asarray(cov, float), B)


