"""The forward Ornstein-Uhlenbeck process dX = -X/2 ds + dW^C in Mercer modes (the paper's eq. ou_sde).

Projecting on the Mercer eigenbasis e_k of C (the paper's "Spectral decoupling of the forward process"), the modes
a_k(s) = <X_s, e_k> are independent scalar OU processes

    da_k = -a_k/2 ds + sqrt(lambda_k) d beta_k,

whose transition is Gaussian (claim T2; Itô's formula for e^{s/2} a_k):

    a_k(s) | a_k(0) ~ N(e^{-s/2} a_k(0), lambda_k (1 - e^{-s})),   stationary variance lambda_k.

In function space this is X_s | X_0 ~ N(e^{-s/2} X_0, (1 - e^{-s}) C): the DDPM forward marginal with
abar = e^{-s} (docs/DESIGN.md, "Mathematical conventions"). Here: the closed-form moments, an exact transition
sampler, an Euler-Maruyama simulator (and the closed-form moments of the Euler-Maruyama chain, to check it
against), and the passage between functions on the grid and their mode coefficients
(`bkediff_minimal.spectra.MercerSpectrum`).

Arrays are numpy float64; a_0 of shape (..., n_modes) broadcasts against eigenvalues of shape (n_modes,).
"""
from __future__ import annotations

import numpy as np

from .spectra import MercerSpectrum


def _check_time(name: str, s) -> np.ndarray:
    s = np.asarray(s, dtype=float)
    if not np.all(np.isfinite(s)) or np.any(s < 0):
        raise ValueError(f"{name} must be finite and >= 0, got {s!r}")
    return s


def _check_lam(lam) -> np.ndarray:
    lam = np.asarray(lam, dtype=float)
    if lam.ndim != 1 or lam.size == 0 or not np.all(np.isfinite(lam)) or np.any(lam < 0):
        raise ValueError("eigenvalues must be a non-empty 1-D array of finite values >= 0")
    return lam


def _rng(rng) -> np.random.Generator:
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be None, an int seed or a numpy Generator, got {type(rng).__name__}")
    return rng


def stationary_variance(eigenvalues) -> np.ndarray:
    """Var(a_k(infinity)) = lambda_k: the OU process leaves N(0, C) invariant."""
    return _check_lam(eigenvalues).copy()


def transition_moments(a0, s, eigenvalues) -> tuple[np.ndarray, np.ndarray]:
    """Mean e^{-s/2} a_0 and variance lambda_k (1 - e^{-s}) of a_k(s) given a_k(0) = a_0 (claim T2)."""
    lam = _check_lam(eigenvalues)
    s = _check_time("s", s)
    a0 = np.asarray(a0, dtype=float)
    mean = np.exp(-s / 2) * a0
    var = np.broadcast_to(lam * -np.expm1(-s), mean.shape if mean.ndim else lam.shape)
    return mean, np.array(var)


def sample_transition(a0, s, eigenvalues, rng=None) -> np.ndarray:
    """Exact draw of a(s) given a(0) = a0: e^{-s/2} a0 + sqrt(lambda (1 - e^{-s})) z, z ~ N(0, I)."""
    mean, var = transition_moments(a0, s, eigenvalues)
    z = _rng(rng).standard_normal(np.broadcast(mean, var).shape)
    return mean + np.sqrt(var) * z


def exact_path(a0, eigenvalues, s_end: float, n_steps: int, rng=None) -> np.ndarray:
    """An exact path on the grid s_j = j s_end / n_steps by chaining exact transitions (no time-step error).

    Returns shape ``(n_steps + 1, *a0.shape)``, the first entry a0."""
    n_steps = _check_steps(n_steps)
    s_end = float(_check_time("s_end", s_end))
    rng = _rng(rng)
    a = np.asarray(a0, dtype=float) * np.ones_like(_check_lam(eigenvalues))
    out = [a]
    for _ in range(n_steps):
        a = sample_transition(a, s_end / n_steps, eigenvalues, rng)
        out.append(a)
    return np.stack(out)


def _check_steps(n_steps) -> int:
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be an integer >= 1, got {n_steps!r}")
    return int(n_steps)


def euler_maruyama(a0, eigenvalues, s_end: float, n_steps: int, rng=None, return_path: bool = False) -> np.ndarray:
    """Euler-Maruyama for da = -a/2 ds + sqrt(lambda) d beta with step ds = s_end / n_steps:

        a_{j+1} = (1 - ds/2) a_j + sqrt(lambda ds) z_j.

    Weak order 1: its moments differ from the exact ones by O(ds) (see `euler_maruyama_moments`). Returns a(s_end),
    or the whole path (n_steps + 1, ...) with return_path=True."""
    lam = _check_lam(eigenvalues)
    n_steps = _check_steps(n_steps)
    ds = float(_check_time("s_end", s_end)) / n_steps
    rng = _rng(rng)
    a = np.asarray(a0, dtype=float) * np.ones_like(lam)
    path = [a] if return_path else None
    for _ in range(n_steps):
        a = (1 - ds / 2) * a + np.sqrt(lam * ds) * rng.standard_normal(a.shape)
        if return_path:
            path.append(a)
    return np.stack(path) if return_path else a


def euler_maruyama_moments(a0, eigenvalues, s_end: float, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form mean and variance of the Euler-Maruyama chain after n steps (a second method for tests):
    mean = r^n a0 and var = lambda ds (1 - r^{2n}) / (1 - r^2), with r = 1 - ds/2."""
    lam = _check_lam(eigenvalues)
    n = _check_steps(n_steps)
    ds = float(_check_time("s_end", s_end)) / n
    r = 1 - ds / 2
    mean = r**n * np.asarray(a0, dtype=float) * np.ones_like(lam)
    geom = n if r * r == 1 else (1 - r ** (2 * n)) / (1 - r * r)
    return mean, lam * ds * geom * np.ones_like(mean)


# ------------------------------------------------------------------------------------- functions <-> modes
def to_modes(x, spectrum: MercerSpectrum) -> np.ndarray:
    """Mode coefficients a_k = <x, e_k>_{L^2} of a function given on the spectrum's grid."""
    return spectrum.coefficients(x)


def from_modes(a, spectrum: MercerSpectrum) -> np.ndarray:
    """The function x(t_i) = sum_k a_k e_k(t_i) on the grid (exact inverse of `to_modes` with all modes)."""
    return spectrum.reconstruct(a)


def sample_function_transition(x0, s, spectrum: MercerSpectrum, rng=None, n_modes: int | None = None) -> np.ndarray:
    """Exact draw of X_s given X_0 = x0 in function space, mode by mode: the modes of x0 move by
    `sample_transition`, and the function is reconstructed. With all modes the result has covariance
    (1 - e^{-s}) K on the grid (Phi Lambda Phi^T = K for the Nyström eigenpairs); `n_modes` truncates the noise
    to the leading modes (the higher modes of x0 then only decay)."""
    a0 = to_modes(x0, spectrum)
    lam = spectrum.eigenvalues.copy()
    if n_modes is not None:
        if int(n_modes) != n_modes or not 1 <= n_modes <= lam.size:
            raise ValueError(f"n_modes must be an integer in [1, {lam.size}], got {n_modes!r}")
        lam[int(n_modes):] = 0.0
    if a0.ndim == 1:
        return from_modes(sample_transition(a0, s, lam, rng), spectrum)
    # (..., modes, channels): move the mode axis last to broadcast against lam
    a = np.moveaxis(sample_transition(np.moveaxis(a0, -2, -1), s, lam, rng), -1, -2)
    return from_modes(a, spectrum)
