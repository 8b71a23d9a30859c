"""Training losses of the paper: MSE, Cameron-Martin and the mixed form (substitution II).

Per sample, with prediction eta_hat and target eta of shape (t_p, d) and the noise's Cholesky factor L:

    MSE             = mean (eta_hat - eta)^2
    Cameron-Martin  = ||L^{-1}(eta_hat - eta)||^2 / (t_p d)        (paper eq. cm_loss; precision-weighted)
    mixed(alpha)    = alpha CM + (1 - alpha) MSE

The CM loss is the squared Cameron-Martin norm of the error, ||v||_C^2 = v^T C^{-1} v, computed by a triangular
solve. Because eta = L xi, ||L^{-1}(eta_hat - eta)||^2 = ||L^{-1} eta_hat - xi||^2: the network is asked to predict
the *white* draw xi after whitening its output, so errors in directions of small eigenvalues of C (rough, high
frequency components) are weighted by 1/lambda_k (see `cameron_martin_loss_spectral` for that form).
With `WhiteNoise`, L = I and the CM loss equals the MSE.
"""
from __future__ import annotations

import torch

from .noise import GaussianNoise


def _check_pair(eta_hat: torch.Tensor, eta: torch.Tensor) -> None:
    if eta_hat.shape != eta.shape:
        raise ValueError(f"eta_hat and eta must have the same shape, got {tuple(eta_hat.shape)} and {tuple(eta.shape)}")
    if eta.ndim < 2:
        raise ValueError(f"expected (..., t_p, channels) tensors, got shape {tuple(eta.shape)}")


def _reduce(per_sample: torch.Tensor, reduction: str) -> torch.Tensor:
    if reduction == "mean":
        return per_sample.mean()
    if reduction == "none":
        return per_sample
    raise ValueError(f"reduction must be 'mean' or 'none', got {reduction!r}")


def mse_loss(eta_hat: torch.Tensor, eta: torch.Tensor, reduction: str = "mean") -> torch.Tensor:
    """Mean squared error per sample (mean over time and channels), averaged over the batch by default."""
    _check_pair(eta_hat, eta)
    per = ((eta_hat - eta) ** 2).flatten(-2).mean(-1)
    return _reduce(per, reduction)


def cameron_martin_loss(
    eta_hat: torch.Tensor, eta: torch.Tensor, noise: GaussianNoise, reduction: str = "mean"
) -> torch.Tensor:
    """||L^{-1}(eta_hat - eta)||^2 / (t_p d) per sample (the paper's Cameron-Martin loss), by triangular solve."""
    _check_pair(eta_hat, eta)
    w = noise.whiten(eta_hat - eta)
    per = (w**2).flatten(-2).mean(-1)
    return _reduce(per, reduction)


def mixed_loss(
    eta_hat: torch.Tensor, eta: torch.Tensor, noise: GaussianNoise, alpha: float, reduction: str = "mean"
) -> torch.Tensor:
    """alpha * Cameron-Martin + (1 - alpha) * MSE, for alpha in [0, 1] (the paper's mixed objective)."""
    alpha = float(alpha)
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must lie in [0, 1], got {alpha}")
    out = 0.0
    if alpha > 0:
        out = out + alpha * cameron_martin_loss(eta_hat, eta, noise, reduction="none")
    if alpha < 1:
        out = out + (1 - alpha) * mse_loss(eta_hat, eta, reduction="none")
    return _reduce(out, reduction)


def cameron_martin_loss_spectral(eta_hat: torch.Tensor, eta: torch.Tensor, noise: GaussianNoise) -> torch.Tensor:
    """The same loss in the eigenbasis of C = U diag(lambda) U^T: sum_k <u_k, v>^2 / lambda_k / (t_p d).

    A second method for tests and for the book's discussion of mode weighting (paper eq. cm_loss_spectral); it
    needs an eigendecomposition and is slower and less accurate than the triangular solve.
    """
    _check_pair(eta_hat, eta)
    lam, U = torch.linalg.eigh(noise.cov)
    v = (eta_hat - eta).to(torch.float64)
    coef = torch.matmul(U.T, v)  # (..., t_p, d): coordinates of v in the eigenbasis
    per = (coef**2 / lam[:, None]).flatten(-2).sum(-1) / (v.shape[-2] * v.shape[-1])
    return per.mean().to(eta.dtype)


def loss_by_name(name: str, noise: GaussianNoise, alpha: float | None = None):
    """`loss(eta_hat, eta)` for name in {'mse', 'cm', 'mixed'} (mixed needs alpha): used by training configs."""
    if name == "mse":
        return lambda eh, e: mse_loss(eh, e)
    if name == "cm":
        return lambda eh, e: cameron_martin_loss(eh, e, noise)
    if name == "mixed":
        if alpha is None:
            raise ValueError("loss 'mixed' needs alpha in [0, 1]")
        return lambda eh, e: mixed_loss(eh, e, noise, alpha)
    raise ValueError(f"loss name must be 'mse', 'cm' or 'mixed', got {name!r}")
