"""Mercer spectra of a covariance operator by the Nyström method with quadrature weights.

The covariance operator of a Gaussian measure on H = L^2[0, 1] with kernel k is (C f)(s) = int k(s, t) f(t) dt;
Mercer's theorem (the paper's Theorem "Mercer's") gives C e_k = lambda_k e_k with lambda_1 >= lambda_2 >= ... > 0
and k(s, t) = sum_k lambda_k e_k(s) e_k(t). On a grid t_1 < ... < t_n with quadrature weights w (trapezoid), the
Nyström discretization replaces the integral by the quadrature sum, (C f)(t_i) ~ sum_j w_j k(t_i, t_j) f(t_j),
and its eigenproblem is the symmetric one

    W^{1/2} K W^{1/2} u_k = lambda_k u_k,      e_k(t_i) = u_k,i / sqrt(w_i),

so that the eigenfunctions are orthonormal in the discrete L^2 inner product <f, g> = sum_i w_i f_i g_i, and the
eigenvalues approximate the operator's: they do not grow with the resolution (docs/DESIGN.md, "Mathematical
conventions"). The raw Gram-matrix eigenvalues (`gram_eigenvalues`) are the other convention: they are about
(n - 1) times larger on [0, 1] and grow with n. Every function here says which it uses.

The spectral identities of the paper's table "Spectral identities associated with the covariance operator":

    operator norm ||C|| = lambda_1,   trace Tr(C) = sum_k lambda_k = int k(t, t) dt,
    Hilbert-Schmidt ||C||_HS^2 = sum_k lambda_k^2 = int int k(s, t)^2 ds dt,
    Cameron-Martin ||h||_{H_C}^2 = sum_k h_k^2 / lambda_k with h_k = <h, e_k>_{L^2},
    effective rank r_eff = Tr(C)^2 / ||C||_HS^2 (the paper's eq. eff_rank),
    best N-term error ||k - k_N||_{L^2([0,1]^2)}^2 = sum_{k > N} lambda_k^2 (the paper's Corollary "Best N-term").

With trapezoid weights the Nyström trace is exactly the trapezoid rule for int k(t, t) dt and the Nyström HS norm
exactly the trapezoid rule for the double integral, so both are quadrature-accurate by construction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular

from .kernels import matern_gram, stable_cholesky, time_grid


# --------------------------------------------------------------------------------------------------- checks
def _check_grid(t) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"grid t must be a 1-D array of at least 2 points, got shape {t.shape}")
    if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
        raise ValueError("grid t must be finite and strictly increasing")
    return t


def _check_square_symmetric(K, name: str = "K") -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.ndim != 2 or K.shape[0] != K.shape[1] or K.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty square matrix, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"{name} contains non-finite entries")
    scale = max(float(np.max(np.abs(K))), 1e-300)
    if not np.allclose(K, K.T, rtol=0.0, atol=1e-10 * scale):
        raise ValueError(f"{name} must be symmetric (max |K - K^T| = {np.max(np.abs(K - K.T)):.3g})")
    return 0.5 * (K + K.T)


def _check_eigenvalues(lam, name: str = "eigenvalues") -> np.ndarray:
    lam = np.asarray(lam, dtype=float)
    if lam.ndim != 1 or lam.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {lam.shape}")
    if not np.all(np.isfinite(lam)):
        raise ValueError(f"{name} must be finite")
    # Round-off can leave eigenvalues of a PSD matrix at -1e-16 relative; anything more negative is an error.
    if np.min(lam) < -1e-8 * max(np.max(np.abs(lam)), 1e-300):
        raise ValueError(f"{name} of a covariance must be >= 0; the smallest is {np.min(lam):.3g}")
    return np.clip(lam, 0.0, None)


# ----------------------------------------------------------------------------------------------- quadrature
def quadrature_weights(t, rule: str = "trapezoid") -> np.ndarray:
    """Quadrature weights w_i with sum_i w_i f(t_i) ~ int_{t_1}^{t_n} f(t) dt.

    rule="trapezoid" (default): w_1 = h_1/2, w_i = (h_{i-1} + h_i)/2, w_n = h_{n-1}/2 (any sorted grid; the weights
    sum to t_n - t_1, the length of the interval). rule="uniform": w_i = (t_n - t_1)/n (a Riemann sum, the
    same as scaling the raw Gram matrix by the cell width; it makes K -> K/n, a convention worth comparing).
    """
    t = _check_grid(t)
    if rule == "trapezoid":
        h = np.diff(t)
        w = np.zeros_like(t)
        w[:-1] += h / 2
        w[1:] += h / 2
        return w
    if rule == "uniform":
        return np.full(t.size, (t[-1] - t[0]) / t.size)
    raise ValueError(f"rule={rule!r}; expected 'trapezoid' or 'uniform'")


# --------------------------------------------------------------------------------------------- eigenpairs
@dataclass(frozen=True)
class MercerSpectrum:
    """Nyström eigenpairs of a covariance operator on a grid.

    Attributes: `t` the grid (n,), `weights` the quadrature weights (n,), `eigenvalues` lambda_k (descending, the
    operator's approximation), `eigenfunctions` (n, n) with column k the values e_k(t_i), orthonormal in the
    weighted inner product sum_i w_i e_k(t_i) e_l(t_i) = delta_kl.
    """

    t: np.ndarray
    weights: np.ndarray
    eigenvalues: np.ndarray
    eigenfunctions: np.ndarray

    @property
    def n(self) -> int:
        return self.t.size

    def _time_first(self, h) -> tuple[np.ndarray, bool]:
        h = np.asarray(h, dtype=float)
        if h.ndim == 1:
            if h.shape[0] != self.n:
                raise ValueError(f"h must have length t_p={self.n}, got shape {h.shape}")
            return h, False
        if h.ndim < 2 or h.shape[-2] != self.n:
            raise ValueError(f"h must have shape (t_p,) or (..., t_p={self.n}, channels), got {h.shape}")
        return h, True

    def coefficients(self, h) -> np.ndarray:
        """Mode coefficients h_k = <h, e_k>_{L^2} = sum_i w_i h(t_i) e_k(t_i) (by quadrature).

        h of shape (t_p,) gives (n_modes,); h of shape (..., t_p, channels) gives (..., n_modes, channels).
        """
        h, batched = self._time_first(h)
        B = self.eigenfunctions * self.weights[:, None]  # (n, modes)
        if not batched:
            return B.T @ h
        return np.einsum("im,...ic->...mc", B, h)

    def reconstruct(self, coeffs) -> np.ndarray:
        """The function on the grid from its mode coefficients: h(t_i) = sum_k h_k e_k(t_i) (inverse of
        `coefficients`; with fewer than n coefficients, the truncated Karhunen-Loève / Mercer sum)."""
        c = np.asarray(coeffs, dtype=float)
        m = c.shape[0] if c.ndim == 1 else c.shape[-2]
        if m > self.n:
            raise ValueError(f"at most n_modes={self.n} coefficients, got {m}")
        E = self.eigenfunctions[:, :m]
        if c.ndim == 1:
            return E @ c
        return np.einsum("im,...mc->...ic", E, c)

    def kernel_truncation(self, N: int) -> np.ndarray:
        """The Mercer partial sum k_N(t_i, t_j) = sum_{k <= N} lambda_k e_k(t_i) e_k(t_j) on the grid."""
        N = _check_count("N", N, self.n)
        E = self.eigenfunctions[:, :N]
        return (E * self.eigenvalues[:N]) @ E.T


def _check_count(name: str, N, n: int, low: int = 0) -> int:
    if int(N) != N or not low <= N <= n:
        raise ValueError(f"{name} must be an integer in [{low}, {n}], got {N!r}")
    return int(N)


def mercer_spectrum(K, t, rule: str = "trapezoid") -> MercerSpectrum:
    """Nyström eigenpairs of the covariance operator with Gram matrix K on grid t (eigenvalues descending).

    Solves the symmetric problem W^{1/2} K W^{1/2} u = lambda u and returns e_k(t_i) = u_k,i / sqrt(w_i).
    """
    t = _check_grid(t)
    K = _check_square_symmetric(K)
    if K.shape[0] != t.size:
        raise ValueError(f"K is {K.shape[0]}x{K.shape[0]} but the grid t has {t.size} points")
    w = quadrature_weights(t, rule)
    if np.any(w <= 0):
        raise ValueError("quadrature weights must be positive")
    s = np.sqrt(w)
    lam, U = np.linalg.eigh(s[:, None] * K * s[None, :])
    order = np.argsort(lam)[::-1]
    lam, U = lam[order], U[:, order]
    E = U / s[:, None]
    # fix the sign of each eigenfunction (first non-negligible value positive) so plots are reproducible
    idx = np.argmax(np.abs(E) > 1e-8 * np.max(np.abs(E), axis=0), axis=0)
    E = E * np.sign(E[idx, np.arange(E.shape[1])])
    return MercerSpectrum(t=t, weights=w, eigenvalues=_check_eigenvalues(lam), eigenfunctions=E)


def nystrom_eigenvalues(K, t, rule: str = "trapezoid") -> np.ndarray:
    """The Nyström eigenvalues of `mercer_spectrum` alone (descending), without the eigenfunctions (cheaper)."""
    t = _check_grid(t)
    K = _check_square_symmetric(K)
    if K.shape[0] != t.size:
        raise ValueError(f"K is {K.shape[0]}x{K.shape[0]} but the grid t has {t.size} points")
    s = np.sqrt(quadrature_weights(t, rule))
    return _check_eigenvalues(np.linalg.eigvalsh(s[:, None] * K * s[None, :])[::-1])


def matern_spectrum(t_p: int, nu: float = 1.5, length_scale: float = 0.3, variance: float = 1.0,
                    rule: str = "trapezoid") -> MercerSpectrum:
    """Nyström spectrum of the Matérn-nu covariance on the grid t_i = i/(t_p - 1) of [0, 1]."""
    t = time_grid(t_p)
    return mercer_spectrum(matern_gram(t, nu=nu, length_scale=length_scale, variance=variance), t, rule=rule)


def gram_eigenvalues(K) -> np.ndarray:
    """Raw eigenvalues of the Gram matrix K (descending): the *matrix* convention, not the operator's.

    On [0, 1] with n points they are about (n - 1) times the Nyström eigenvalues, so the trace is n sigma^2.
    """
    K = _check_square_symmetric(K)
    return _check_eigenvalues(np.linalg.eigvalsh(K)[::-1], "Gram eigenvalues")


# ------------------------------------------------------------------------------------ spectral identities
def trace(eigenvalues) -> float:
    """Tr(C) = sum_k lambda_k (the trace identity of Mercer's theorem)."""
    return float(np.sum(_check_eigenvalues(eigenvalues)))


def hilbert_schmidt_norm(eigenvalues) -> float:
    """||C||_HS = (sum_k lambda_k^2)^{1/2}."""
    return float(np.sqrt(np.sum(_check_eigenvalues(eigenvalues) ** 2)))


def operator_norm(eigenvalues) -> float:
    """||C|| = lambda_1 (largest eigenvalue of a positive self-adjoint operator)."""
    return float(np.max(_check_eigenvalues(eigenvalues)))


def effective_rank(eigenvalues) -> float:
    """r_eff = Tr(C)^2 / ||C||_HS^2 = (sum lambda_k)^2 / sum lambda_k^2 (the paper's eq. eff_rank).

    Equals N for N equal eigenvalues and is close to 1 when one mode dominates. Invariant under scaling of the
    eigenvalues, so the variance sigma^2 and the Nyström/Gram convention change it only through the grid.
    """
    lam = _check_eigenvalues(eigenvalues)
    hs2 = float(np.sum(lam**2))
    if hs2 == 0.0:
        raise ValueError("effective rank of the zero operator is undefined (all eigenvalues are 0)")
    return float(np.sum(lam)) ** 2 / hs2


def best_n_term_error(eigenvalues, N: int) -> float:
    """||k - k_N||_{L^2([0,1]^2)} = (sum_{k > N} lambda_k^2)^{1/2}: the error of the best rank-N approximation
    (Eckart-Young; the paper's Corollary "Best N-term approximation"). Eigenvalues must be sorted descending."""
    lam = _check_eigenvalues(eigenvalues)
    if np.any(np.diff(lam) > 1e-12 * max(lam[0], 1e-300)):
        raise ValueError("eigenvalues must be sorted in descending order")
    N = _check_count("N", N, lam.size)
    return float(np.sqrt(np.sum(lam[N:] ** 2)))


@dataclass(frozen=True)
class DecayFit:
    """Least-squares fit log lambda_k = intercept + slope log k over k_min <= k <= k_max (1-based)."""

    slope: float
    intercept: float
    k_min: int
    k_max: int

    def __str__(self) -> str:
        return f"slope {self.slope:.3f} over k = {self.k_min}..{self.k_max}"


def decay_exponent(eigenvalues, k_min: int, k_max: int) -> DecayFit:
    """The measured decay exponent of lambda_k ~ k^slope: log-log least squares over k = k_min..k_max.

    Theory (Matérn-nu in dimension 1, Weyl asymptotics of the spectral density (omega^2 + 2 nu / l^2)^{-nu-1/2}):
    slope -> -(2 nu + 1), i.e. -4 for nu = 3/2, but only for k well above the kernel's corner frequency
    (omega_k ~ k pi >> sqrt(2 nu)/l) and well below the grid's resolution (k << t_p).
    """
    lam = _check_eigenvalues(eigenvalues)
    if int(k_min) != k_min or int(k_max) != k_max or not 1 <= k_min < k_max <= lam.size:
        raise ValueError(f"need integers 1 <= k_min < k_max <= {lam.size}, got k_min={k_min!r}, k_max={k_max!r}")
    seg = lam[k_min - 1:k_max]
    if np.any(seg <= 0):
        raise ValueError(f"eigenvalues over k = {k_min}..{k_max} must be > 0 to fit a power law "
                         "(reduce k_max below the round-off floor)")
    k = np.arange(k_min, k_max + 1, dtype=float)
    slope, intercept = np.polyfit(np.log(k), np.log(seg), 1)
    return DecayFit(float(slope), float(intercept), int(k_min), int(k_max))


# ------------------------------------------------------------------------------------ Cameron-Martin norm
def cameron_martin_norm_sq(h, spectrum: MercerSpectrum, rtol: float = 1e-10) -> np.ndarray | float:
    """Spectral Cameron-Martin norm ||h||_{H_C}^2 = sum_k h_k^2 / lambda_k, h_k = <h, e_k>_{L^2} (the paper's
    table of spectral identities), truncated to the modes with lambda_k > rtol * lambda_1.

    The truncation is what makes the sum computable at all: the smallest Nyström eigenvalues sit at round-off
    level. With rtol = 0 the sum equals the discrete form h^T K^{-1} h exactly, for any positive weights: with
    h_k = u_k^T W^{1/2} h, sum_k h_k^2 / lambda_k = h^T W^{1/2} (W^{1/2} K W^{1/2})^{-1} W^{1/2} h = h^T K^{-1} h
    (see `cameron_martin_norm_sq_gram`); the two differ only by the truncation. h of shape (t_p,) gives a float;
    (..., t_p, channels) sums the channels.
    """
    rtol = float(rtol)
    if not 0.0 <= rtol < 1.0:
        raise ValueError(f"rtol must be in [0, 1), got {rtol!r}")
    lam = spectrum.eigenvalues
    keep = lam > rtol * lam[0]
    c = spectrum.coefficients(h)
    if c.ndim == 1:
        return float(np.sum(c[keep] ** 2 / lam[keep]))
    return np.sum(c[..., keep, :] ** 2 / lam[keep][:, None], axis=(-2, -1))


def cameron_martin_norm_sq_gram(h, K, max_jitter: float = 1e-2) -> np.ndarray | float:
    """Discrete Cameron-Martin norm h^T K^{-1} h of the grid values (two triangular solves with chol(K + jitter),
    never an explicit inverse). It is the squared RKHS norm of the minimum-norm interpolant of the grid values, so
    on nested grids it is non-decreasing in the resolution and converges to ||h||_{H_C}^2 iff h is in the
    Cameron-Martin space. Also twice KL(N(h, K) || N(0, K)).
    """
    K = _check_square_symmetric(K)
    h = np.asarray(h, dtype=float)
    n = K.shape[0]
    L, _ = stable_cholesky(K, max_jitter=max_jitter)
    if h.ndim == 1:
        if h.shape[0] != n:
            raise ValueError(f"h must have length t_p={n}, got shape {h.shape}")
        z = _tri_solve(L, h[:, None])[:, 0]
        return float(z @ z)
    if h.ndim < 2 or h.shape[-2] != n:
        raise ValueError(f"h must have shape (t_p,) or (..., t_p={n}, channels), got {h.shape}")
    hb = np.moveaxis(h, -2, 0).reshape(n, -1)
    z = _tri_solve(L, hb)
    return np.sum((z**2).reshape((n,) + h.shape[:-2] + h.shape[-1:]), axis=(0, -1))


def _tri_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    return solve_triangular(L, B, lower=True)


# ------------------------------------------------------------------- Cameron-Martin theorem, regularity
def shift_kl(h, K, max_jitter: float = 1e-2) -> np.ndarray | float:
    """KL(N(h, K) || N(0, K)) = h^T K^{-1} h / 2 on the grid: the discrete face of the Cameron-Martin theorem
    (N(h, C) and N(0, C) are equivalent iff h is in the Cameron-Martin space, and then the KL divergence is
    ||h||_{H_C}^2 / 2; otherwise they are mutually singular and the grid KL grows without bound)."""
    return 0.5 * cameron_martin_norm_sq_gram(h, K, max_jitter=max_jitter)


def shift_total_variation(h, K, max_jitter: float = 1e-2) -> np.ndarray | float:
    """Total variation distance ``sup_A |N(h, K)(A) - N(0, K)(A)| = 2 Phi(||h||_K / 2) - 1`` (the two Gaussians differ
    only along the whitened direction K^{-1/2} h); -> 1 (mutual singularity) as the discrete CM norm diverges."""
    from scipy.special import erf

    r = np.sqrt(cameron_martin_norm_sq_gram(h, K, max_jitter=max_jitter))
    return erf(r / (2 * np.sqrt(2)))  # 2 Phi(r/2) - 1 = erf(r / (2 sqrt 2))


def gaussian_kl(cov0, cov1, mean0=None, mean1=None, max_jitter: float = 1e-2) -> float:
    """KL(N(m0, S0) || N(m1, S1)) = [tr(S1^{-1} S0) - n + (m1 - m0)^T S1^{-1} (m1 - m0) + log det S1 - log det S0]/2,
    through Cholesky factors (for comparing noise laws, e.g. a white-noise step against a colored one)."""
    S0 = _check_square_symmetric(cov0, "cov0")
    S1 = _check_square_symmetric(cov1, "cov1")
    if S0.shape != S1.shape:
        raise ValueError(f"cov0 and cov1 must have the same shape, got {S0.shape} and {S1.shape}")
    n = S0.shape[0]
    L0, _ = stable_cholesky(S0, max_jitter=max_jitter, name="cov0")
    L1, _ = stable_cholesky(S1, max_jitter=max_jitter, name="cov1")
    A = _tri_solve(L1, L0)  # L1^{-1} L0: tr(S1^{-1} S0) = ||A||_F^2
    dm = np.zeros(n) if mean0 is None and mean1 is None else (
        (np.zeros(n) if mean1 is None else np.asarray(mean1, float))
        - (np.zeros(n) if mean0 is None else np.asarray(mean0, float)))
    z = _tri_solve(L1, dm[:, None])[:, 0]
    logdet = 2 * (np.sum(np.log(np.diag(L1))) - np.sum(np.log(np.diag(L0))))
    return float(0.5 * (np.sum(A**2) - n + z @ z + logdet))


def _time_axis(x, t) -> tuple[np.ndarray, np.ndarray]:
    t = _check_grid(t)
    x = np.asarray(x, dtype=float)
    axis = 0 if x.ndim == 1 else -2
    if x.shape[axis] != t.size:
        raise ValueError(f"x must have the time axis of length t_p={t.size} ({'axis 0' if axis == 0 else 'axis -2'}), "
                         f"got shape {x.shape}")
    return x, t


def quadratic_variation(x, t) -> np.ndarray | float:
    """Sum of squared increments sum_i (x_{i+1} - x_i)^2 over the grid (time axis 0 for 1-D x, else -2, channels
    summed). -> 0 like the grid step for C^1 paths, -> 1 for a Brownian path on [0, 1], and grows like t_p for
    independent per-point noise."""
    x, t = _time_axis(x, t)
    d = np.diff(x, axis=0 if x.ndim == 1 else -2)
    return float(np.sum(d**2)) if x.ndim == 1 else np.sum(d**2, axis=(-2, -1))


def h1_seminorm_sq(x, t) -> np.ndarray | float:
    """Dirichlet energy int x'(t)^2 dt by finite differences, sum_i (x_{i+1} - x_i)^2 / (t_{i+1} - t_i): finite in
    the limit iff the path is in the Sobolev space H^1 (Matérn-3/2 samples are; white per-point noise is not)."""
    x, t = _time_axis(x, t)
    d = np.diff(x, axis=0 if x.ndim == 1 else -2)
    dt = np.diff(t)
    if x.ndim == 1:
        return float(np.sum(d**2 / dt))
    return np.sum(d**2 / dt[:, None], axis=(-2, -1))


def growth_exponent(sizes, values) -> float:
    """Slope p of the log-log least-squares fit values ~ sizes^p (how a quantity scales with the resolution)."""
    sizes, values = np.asarray(sizes, dtype=float), np.asarray(values, dtype=float)
    if sizes.shape != values.shape or sizes.ndim != 1 or sizes.size < 2:
        raise ValueError(f"sizes and values must be 1-D arrays of the same length >= 2, got {sizes.shape}, "
                         f"{values.shape}")
    if np.any(sizes <= 0) or np.any(values <= 0):
        raise ValueError("sizes and values must be > 0 for a log-log fit")
    return float(np.polyfit(np.log(sizes), np.log(values), 1)[0])
