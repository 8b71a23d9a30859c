"""Equivalence and singularity of Gaussian measures, scores and the Girsanov bound, in closed form.

The chapters "Equivalence and singularity of Gaussian measures", "Score, Tweedie and time reversal in a Hilbert
space" and "A bound that holds: Girsanov and Pinsker" use these functions. Two settings:

* **On a grid** (any t_p): Gaussian laws are given by their grid mean and covariance and compared with the closed-form
  KL divergence (`spectra.gaussian_kl`). `relative_covariance_eigenvalues` gives the spectrum of
  K1^{-1/2} K0 K1^{-1/2} - I, the operator of the Feldman-Hájek theorem: the laws stay equivalent in the continuum
  iff it stays Hilbert-Schmidt (sum of squares bounded) and the mean difference stays in the Cameron-Martin space.
* **In Mercer modes** (any number of modes, so the continuum limit is a limit of sums): data N(m, Gamma) whose
  covariance is diagonal in the eigenbasis of the noise covariance C = diag(lambda_k). The forward OU process
  dX = -X/2 ds + dW^C (chapter "The forward OU process in Mercer modes") then decouples into scalar processes, and the
  reverse-time SDE, its score, and a model with a per-mode error are scalar linear SDEs whose laws are Gaussian with
  moments that solve ODEs. `girsanov_bound_modes` evaluates both sides of the Girsanov bound

      KL(p_{s_min} || p^theta_{s_min})
          <= KL(p_S || N(0, C)) + 1/2 int_{s_min}^S E||C^{-1/2}(eta_theta - eta*)||^2 / sigma_s^2 ds

  (sigma_s^2 = 1 - e^{-s}; eta* = E[eta | X_s] the exact denoiser), in continuous time, so the only gap is the
  data-processing inequality from paths to marginals. The time discretization of a sampler adds a third term; for
  the DDPM chain on a grid `resolution.girsanov_bound` computes it.

Conventions: KL(P || Q) = E_P log dP/dQ; eigenvalues and variances are positive 1-D arrays broadcasting together.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from .kernels import stable_cholesky
from .spectra import cameron_martin_norm_sq_gram, gaussian_kl


def _pos(name: str, v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.size == 0 or not np.all(np.isfinite(v)) or np.any(v <= 0):
        raise ValueError(f"{name} must be a non-empty array of finite values > 0")
    return v


# ------------------------------------------------------------------------------------------------ on a grid
def relative_covariance_eigenvalues(cov0, cov1) -> np.ndarray:
    """Eigenvalues nu_j of K1^{-1/2} K0 K1^{-1/2} - I (generalized eigenvalues of (K0, K1) minus 1), descending.

    Feldman-Hájek: N(m0, C0) and N(m1, C1) are equivalent iff C1^{-1/2} C0 C1^{-1/2} - I is Hilbert-Schmidt (with
    I + it invertible) and m0 - m1 lies in the Cameron-Martin space; otherwise they are mutually singular. On refining
    grids, sum nu_j^2 stays bounded in the first case and grows without bound in the second."""
    K0, K1 = np.asarray(cov0, float), np.asarray(cov1, float)
    L1, _ = stable_cholesky(K1, name="cov1")
    A = np.linalg.solve(L1, np.linalg.solve(L1, K0).T)  # L1^{-1} K0 L1^{-T}
    return np.sort(np.linalg.eigvalsh(0.5 * (A + A.T)))[::-1] - 1.0


def kl_from_relative_eigenvalues(nu, mean_cm_sq: float = 0.0) -> float:
    """KL(N(m0, C0) || N(m1, C1)) = 1/2 sum_j [nu_j - log(1 + nu_j)] + 1/2 ||m0 - m1||^2_{C1}, nu the eigenvalues of
    `relative_covariance_eigenvalues(C0, C1)`. Each term is >= nu_j^2 / (2 (1 + nu_j)) - small, ~ nu_j^2 / 4 for small
    nu_j: the KL is finite in the continuum iff sum nu_j^2 is (given I + nu > 0 bounded away from 0)."""
    nu = np.asarray(nu, float)
    if np.any(nu <= -1):
        raise ValueError("relative eigenvalues must be > -1 (positive definite covariances)")
    return float(0.5 * np.sum(nu - np.log1p(nu)) + 0.5 * mean_cm_sq)


def rank_one_kl(v, K) -> float:
    """KL(N(0, K + v v^T) || N(0, K)) = (q - log(1 + q)) / 2 with q = v^T K^{-1} v: finite in the continuum iff v
    lies in the Cameron-Martin space of K (q is its discrete Cameron-Martin norm squared)."""
    q = float(cameron_martin_norm_sq_gram(np.asarray(v, float), K))
    return 0.5 * (q - math.log1p(q))


def scaled_kl(rho: float, n: int) -> float:
    """KL(N(0, rho K) || N(0, K)) = n (rho - 1 - log rho) / 2 on n grid values: linear in n for every rho != 1, so
    N(0, rho C) and N(0, C) are mutually singular in the continuum."""
    if rho <= 0:
        raise ValueError(f"rho must be > 0, got {rho}")
    return 0.5 * int(n) * (rho - 1 - math.log(rho))


def ou_transition_kl(x, y, s: float, K) -> float:
    """KL(P_s(x, .) || P_s(y, .)) for the OU transition P_s(x, .) = N(e^{-s/2} x, (1 - e^{-s}) C) on a grid with Gram
    matrix K: e^{-s} ||x - y||^2_C / (2 (1 - e^{-s})). Finite in the continuum iff x - y is in the Cameron-Martin
    space: the transition kernels from two starts are mutually singular otherwise (the process is not strong Feller)."""
    if not s > 0:
        raise ValueError(f"s must be > 0, got {s}")
    d = np.asarray(x, float) - np.asarray(y, float)
    return float(math.exp(-s) * cameron_martin_norm_sq_gram(d, K) / (2 * -math.expm1(-s)))


def grid_kl(law0, law1, sizes) -> np.ndarray:
    """KL(law0 || law1) on each grid size: `law(t_p)` returns (mean or None, covariance) on that grid."""
    out = []
    for n in sizes:
        m0, S0 = law0(int(n))
        m1, S1 = law1(int(n))
        out.append(gaussian_kl(S0, S1, m0, m1))
    return np.array(out)


# ---------------------------------------------------------------------------------------------- in Mercer modes
def forward_variance(s, gamma, lam) -> np.ndarray:
    """Var of mode k of X_s: v_k(s) = e^{-s} gamma_k + (1 - e^{-s}) lambda_k (data variance gamma_k, noise lambda_k)."""
    s = np.asarray(s, float)
    return np.exp(-s) * np.asarray(gamma, float) + -np.expm1(-s) * np.asarray(lam, float)


def mode_kl(mean0, var0, mean1, var1) -> np.ndarray:
    """Per-mode KL(N(mean0, var0) || N(mean1, var1)) of independent scalar Gaussians (sum it for the total)."""
    var0, var1 = _pos("var0", var0), _pos("var1", var1)
    r = var0 / var1
    return 0.5 * (r - 1 - np.log(r) + (np.asarray(mean0, float) - np.asarray(mean1, float)) ** 2 / var1)


def mode_bhattacharyya(mean0, var0, mean1, var1) -> np.ndarray:
    """Per-mode Bhattacharyya coefficient int sqrt(p0 p1) of two scalar Gaussians,
    sqrt(2 s0 s1 / (s0^2 + s1^2)) exp(-(m0 - m1)^2 / (4 (s0^2 + s1^2))), s^2 the variances. For independent modes the
    coefficient of the product is the product, and 1 - BC <= TV <= sqrt(1 - BC^2) (Le Cam): a lower bound on the TV
    of the whole law that tends to 1 iff the laws become singular."""
    var0, var1 = _pos("var0", var0), _pos("var1", var1)
    d = np.asarray(mean0, float) - np.asarray(mean1, float)
    return np.sqrt(2 * np.sqrt(var0 * var1) / (var0 + var1)) * np.exp(-d**2 / (4 * (var0 + var1)))


def tweedie_eta_modes(y, s: float, mean, gamma, lam) -> np.ndarray:
    """The exact denoiser in modes, E[eta_k | X_s = y] = sigma_s lambda_k (y_k - e^{-s/2} m_k) / v_k(s), so that
    C grad log p_s(y) = -E[eta | X_s = y] / sigma_s (Tweedie)."""
    sig = math.sqrt(-math.expm1(-s))
    v = forward_variance(s, gamma, lam)
    return sig * np.asarray(lam, float) * (np.asarray(y, float) - math.exp(-s / 2) * np.asarray(mean, float)) / v


def girsanov_bound_modes(lam, gamma, mean=None, gain_error=0.0, bias=0.0, S: float = 10.0, s_min: float = 1e-3,
                         prior_start: bool = True, rtol: float = 1e-9) -> dict:
    """Both sides of the continuous-time Girsanov bound for co-diagonal Gaussian data, mode by mode.

    Data X_0 ~ N(m, diag gamma) in the eigenbasis of C = diag(lam); forward OU dX = -X/2 ds + dW^C. The model's
    denoiser is eta_theta_k(y, s) = (1 + g_k) eta*_k(y, s) + sigma_s b_k with g = gain_error and b = bias per mode
    (arrays or scalars), so the drift error is (eta_theta - eta*) / sigma_s = g_k eta*_k / sigma_s + b_k.

    The model's reverse SDE dY = [Y/2 - eta_theta(Y, s)/sigma_s] dtau + dW^C, s = S - tau, is started at N(0, C)
    (`prior_start`; else at the exact p_S) and run down to s_min. Returned (sums over modes, and per-mode arrays with
    the suffix `_k`):

    - 'prior' = KL(p_S || N(0, C)) (0 if not prior_start);
    - 'score' = 1/2 int_{s_min}^S E_{p_s} ||C^{-1/2}(eta_theta - eta*)||^2 / sigma_s^2 ds, in closed form per mode:
      1/2 int [g_k^2 lam_k / v_k(s) + b_k^2 / lam_k] ds;
    - 'bound' = prior + score (the KL between the path laws, by Girsanov: exact for paths);
    - 'kl' = KL(p_{s_min} || p^theta_{s_min}), the exact KL of the marginals (moment ODEs of the linear SDE);
    - 'pinsker' = sqrt(bound / 2) (capped at 1) >= TV(p_{s_min}, p^theta_{s_min}); 'tv_pinsker_exact' = sqrt(kl / 2).
    """
    lam = _pos("lam", lam)
    gamma = np.broadcast_to(_pos("gamma", gamma), lam.shape).astype(float)
    m = np.zeros_like(lam) if mean is None else np.broadcast_to(np.asarray(mean, float), lam.shape).astype(float)
    g = np.broadcast_to(np.asarray(gain_error, float), lam.shape).astype(float)
    b = np.broadcast_to(np.asarray(bias, float), lam.shape).astype(float)
    if not 0 < s_min < S:
        raise ValueError(f"need 0 < s_min < S, got s_min={s_min}, S={S}")
    K = lam.size

    def rhs(tau, z):
        s = S - tau
        M, V = z[:K], z[K:2 * K]
        v = forward_variance(s, gamma, lam)
        c = math.exp(-s / 2)
        # drift: y/2 - [(1+g) lam (y - c m)/v * sig + sig b] / sig = y/2 - (1+g) lam (y - c m)/v - b
        a = 0.5 - (1 + g) * lam / v
        dM = a * M + (1 + g) * lam * c * m / v - b
        dV = 2 * a * V + lam
        dI = 0.5 * (g**2 * lam / v + b**2 / lam)          # the score term's integrand, per mode
        return np.concatenate([dM, dV, dI])

    M0 = np.zeros(K) if prior_start else math.exp(-S / 2) * m
    V0 = lam.copy() if prior_start else forward_variance(S, gamma, lam)
    atol = np.concatenate([1e-12 * np.sqrt(lam), 1e-12 * lam, np.full(K, 1e-12)])
    sol = solve_ivp(rhs, (0.0, S - s_min), np.concatenate([M0, V0, np.zeros(K)]), method="LSODA", rtol=rtol,
                    atol=atol)
    if not sol.success:
        raise RuntimeError(f"moment ODE failed: {sol.message}")
    zf = sol.y[:, -1]
    M, V, score_k = zf[:K], zf[K:2 * K], zf[2 * K:]
    prior_k = mode_kl(math.exp(-S / 2) * m, forward_variance(S, gamma, lam), 0.0, lam) if prior_start else np.zeros(K)
    kl_k = mode_kl(math.exp(-s_min / 2) * m, forward_variance(s_min, gamma, lam), M, V)
    bound = float(prior_k.sum() + score_k.sum())
    kl = float(kl_k.sum())
    return {"prior": float(prior_k.sum()), "score": float(score_k.sum()), "bound": bound, "kl": kl,
            "pinsker": float(min(1.0, math.sqrt(bound / 2))), "tv_pinsker_exact": float(min(1.0, math.sqrt(kl / 2))),
            "prior_k": prior_k, "score_k": score_k, "kl_k": kl_k, "model_mean_k": M, "model_var_k": V}


def reverse_sde_moments(lam, gamma, mean=None, S: float = 10.0, s_min: float = 1e-3, prior_start: bool = False,
                        rtol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance per mode at s_min of the exact reverse-time SDE dY = [Y/2 + C grad log p_s(Y)] dtau + dW^C
    (Anderson 1982) started at p_S (or at N(0, C) with `prior_start`): equal to the forward marginal's moments
    e^{-s_min/2} m_k and v_k(s_min) when started at p_S."""
    r = girsanov_bound_modes(lam, gamma, mean, 0.0, 0.0, S, s_min, prior_start, rtol)
    return r["model_mean_k"], r["model_var_k"]

