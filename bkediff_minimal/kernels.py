"""Matérn covariance kernels, Gram matrices and a stable Cholesky factor (substitution I of the paper).

The Matérn family (Rasmussen & Williams 2006, eq. 4.14),

    k_nu(r) = sigma^2 2^{1-nu} / Gamma(nu) (sqrt(2 nu) r / l)^nu K_nu(sqrt(2 nu) r / l),

has closed forms at half-integer nu (R&W eq. 4.16):

    nu = 1/2: sigma^2 exp(-r/l)
    nu = 3/2: sigma^2 (1 + sqrt(3) r/l) exp(-sqrt(3) r/l)          (the paper's kernel; PushT l = 0.3, sigma^2 = 1)
    nu = 5/2: sigma^2 (1 + sqrt(5) r/l + 5 r^2/(3 l^2)) exp(-sqrt(5) r/l)

The Gram matrix on a time grid t_1 < ... < t_p is ``K_ij = k(|t_i - t_j|)``; colored noise is eta = L xi with
L = chol(K + jitter I). The condition number of K grows quickly with the resolution (about t_p^4 for nu = 3/2),
so `stable_cholesky` adds the smallest jitter from a geometric ladder that lets the factorization succeed, and
reports it.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import special

CLOSED_FORM_NU = (0.5, 1.5, 2.5)


class CholeskyError(ValueError):
    """A matrix that will not factor even with the largest allowed jitter."""


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def time_grid(t_p: int) -> np.ndarray:
    """The uniform grid t_i = i / (t_p - 1), i = 0..t_p-1, on [0, 1] (docs/DESIGN.md, "Mathematical conventions")."""
    if int(t_p) != t_p or t_p < 2:
        raise ValueError(f"t_p must be an integer >= 2, got {t_p!r}")
    return np.linspace(0.0, 1.0, int(t_p))


def matern(r, nu: float = 1.5, length_scale: float = 1.0, variance: float = 1.0) -> np.ndarray:
    """Matérn kernel k_nu(r) as a function of the distance r >= 0 (R&W eq. 4.14; closed forms eq. 4.16).

    nu in {1/2, 3/2, 5/2} uses the closed form; any other nu > 0 the modified Bessel function K_nu.
    """
    nu = _check_positive("nu", nu)
    length_scale = _check_positive("length_scale", length_scale)
    variance = _check_positive("variance", variance)
    r = np.abs(np.asarray(r, dtype=float))
    if nu == 0.5:
        return variance * np.exp(-r / length_scale)
    if nu == 1.5:
        z = math.sqrt(3.0) * r / length_scale
        return variance * (1.0 + z) * np.exp(-z)
    if nu == 2.5:
        z = math.sqrt(5.0) * r / length_scale
        return variance * (1.0 + z + z**2 / 3.0) * np.exp(-z)
    return matern_bessel(r, nu, length_scale, variance)


def matern_bessel(r, nu: float, length_scale: float = 1.0, variance: float = 1.0) -> np.ndarray:
    """The general Matérn kernel through K_nu (R&W eq. 4.14), for 0 < nu <= 100; k(0) = sigma^2 by continuity.

    Above nu = 100, K_nu overflows in double precision near r = 0; use the squared-exponential limit instead.
    """
    nu = _check_positive("nu", nu)
    if nu > 100:
        raise ValueError(f"nu must be <= 100 for the Bessel form (K_nu overflows), got {nu}")
    length_scale = _check_positive("length_scale", length_scale)
    variance = _check_positive("variance", variance)
    r = np.abs(np.asarray(r, dtype=float))
    z = math.sqrt(2.0 * nu) * r / length_scale
    out = np.full(z.shape, variance)
    pos = z > 0
    zp = z[pos]
    # log-space prefactor avoids overflow of z^nu and Gamma(nu) for large nu
    log_pref = (1.0 - nu) * math.log(2.0) - special.gammaln(nu) + nu * np.log(zp)
    out[pos] = variance * np.exp(log_pref) * special.kv(nu, zp)
    return out


def _check_grid(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"grid t must be a non-empty 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("grid t must contain only finite values")
    if t.size > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("grid t must be strictly increasing (sorted, no repeated points)")
    return t


def matern_gram(t, nu: float = 1.5, length_scale: float = 0.3, variance: float = 1.0) -> np.ndarray:
    """Gram matrix ``K_ij = k_nu(|t_i - t_j|)`` on a strictly increasing grid `t` (float64)."""
    t = _check_grid(t)
    return matern(np.abs(t[:, None] - t[None, :]), nu=nu, length_scale=length_scale, variance=variance)


def stable_cholesky(K, max_jitter: float = 1e-2, name: str = "K") -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of K + jitter I with the smallest jitter that works, and that jitter.

    Tries jitter = 0, then 1e-12, 1e-11, ... times the mean diagonal, up to `max_jitter` times the mean diagonal.
    Raises `CholeskyError` naming `name` when even that fails (the matrix is not positive semi-definite, or is
    too ill-conditioned for the allowed jitter), and ValueError for a non-square, non-symmetric or non-finite K.
    """
    K = np.asarray(K, dtype=float)
    if K.ndim != 2 or K.shape[0] != K.shape[1] or K.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty square matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"{name} contains non-finite entries")
    scale = float(np.mean(np.diag(K)))
    if not scale > 0:
        raise CholeskyError(f"{name} has a non-positive mean diagonal ({scale:g}); it is not a covariance matrix")
    if not np.allclose(K, K.T, rtol=1e-10, atol=1e-12 * scale):
        raise ValueError(f"{name} is not symmetric (max |K - K^T| = {np.max(np.abs(K - K.T)):.3g})")
    max_jitter = _check_positive("max_jitter", max_jitter)
    ladder = [0.0] + [10.0**e for e in range(-12, 1) if 10.0**e <= max_jitter * (1 + 1e-12)]
    eye = np.eye(K.shape[0])
    for rel in ladder:
        try:
            L = np.linalg.cholesky(K + rel * scale * eye)
        except np.linalg.LinAlgError:
            continue
        if np.all(np.isfinite(L)) and np.all(np.diag(L) > 0):
            return L, rel * scale
    raise CholeskyError(
        f"{name} ({K.shape[0]}x{K.shape[0]}) did not factor with jitter up to max_jitter={max_jitter:g} x mean "
        f"diagonal; its smallest eigenvalue is {np.linalg.eigvalsh(K).min():.3g} (a valid covariance has all "
        f"eigenvalues >= 0)"
    )
