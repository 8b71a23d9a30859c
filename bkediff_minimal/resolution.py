"""Resolution independence, measured (chapter 06): data with computable truth, exact laws, distances, bounds.

The paper's Theorem 1 (claim T7) bounds TV(mu_theta, mu_data) by C1 sqrt(L_CM) + C2 e^{-T/2} with constants
independent of the resolution. To measure what happens as the grid refines, everything here is defined on [0, 1]
and discretized on the grid t_i = i/(t_p - 1) of any size:

* **Data laws.** `GPLaw` is a Gaussian process N(m, Sigma) with a Matérn covariance and a mean function; `TARGETS`
  holds laws equivalent to the colored noise law N(0, C) in the limit (Feldman-Hájek: same Matérn smoothness and
  sigma^2 / l^{2 nu}, Zhang 2004; a mean in the Cameron-Martin space) and laws singular to it (rougher or smoother
  Matérn, a mean with a kink, outside the Cameron-Martin space); `GPMixture` a two-component mixture.
* **Exact laws of samplers.** A denoiser that is affine in x at every step, eps(x, t) = G_t x + c_t (the exact
  denoiser of Gaussian data, or an `FNO1d` with ``activation=None``), makes every DDPM step affine, so the
  sampler's output is exactly Gaussian: `affine_maps` reads (G_t, c_t) off the model, `sampler_law` propagates the
  mean and covariance (the mean-carrying form of `diffusion.exact_output_covariance`).
* **Distances.** KL in closed form (`spectra.gaussian_kl`), the Hellinger affinity in closed form and the two-sided
  TV bounds it gives, TV by Monte Carlo with its standard error, and for the mixture the energy distance in
  L^2[0, 1] (by quadrature, so it has a limit as the grid refines) with a block standard error.
* **The Girsanov bound** (`girsanov_bound`), discretized exactly by the chain rule of KL along the DDPM chain:

      KL(q_0 || p_0) <= KL(q_{N-1} || N(0, C)) + sum_{t>=1} D_t + 1/2 sum_{t>=1} w_t E||C^{-1/2}(eps_theta - eps*)||^2,

  q the forward (data) chain, p the sampler's, level 0 the last noisy level; D_t is the time-discretization term
  (the DDPM reverse kernel's variance beta_tilde_t C against the true one) and w_t = beta_t / (alpha_t (1 - abar_{t-1}))
  ~ ds / sigma_s^2, the discretization of 1/2 int E||C^{-1/2}(.)||^2 / sigma_s^2 ds. Pinsker then bounds the TV.

`run_resolution` is the experiment of chapter 06 (cached): affine FNOs trained at one resolution in every arm
(white or colored noise, MSE or Cameron-Martin loss, literal or xi-parameterized) and sampled at many, the same arms
trained at each resolution with the same budget, the exact denoiser as the ceiling, and nonlinear FNOs on the
mixture. `t7_rule` turns its numbers into the status of claim T7.
"""
from __future__ import annotations

import copy
import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, ClassVar

import numpy as np
import torch
from scipy.linalg import solve_triangular
from torch import nn

from .diffusion import GaussianDenoiser, GaussianMixtureDenoiser, NoiseSchedule, ddpm_sample
from .experiments import artifacts
from .experiments.config import ExperimentConfig
from .kernels import matern_gram, stable_cholesky, time_grid
from .nets.fno import FNO1d
from .noise import ColoredNoise, GaussianNoise, WhiteNoise
from .spectra import gaussian_kl, mercer_spectrum, quadrature_weights
from .training import train_denoiser

NOISE_NU, NOISE_LENGTH_SCALE, NOISE_VARIANCE = 1.5, 0.3, 1.0  # the colored noise C of every colored arm


@functools.lru_cache(maxsize=64)
def make_noise(kind: str, t_p: int, dtype: torch.dtype = torch.float32) -> GaussianNoise:
    """The forward noise of an arm on the grid of size t_p: 'white' (C = I) or 'colored' (Matérn-3/2, l = 0.3)."""
    if kind == "white":
        return WhiteNoise(int(t_p), dtype=dtype)
    if kind == "colored":
        return ColoredNoise(int(t_p), length_scale=NOISE_LENGTH_SCALE, variance=NOISE_VARIANCE, nu=NOISE_NU,
                            dtype=dtype)
    raise ValueError(f"noise kind must be 'white' or 'colored', got {kind!r}")


# ------------------------------------------------------------------------------------------------ data laws
@dataclass(frozen=True)
class GPLaw:
    """A Gaussian process N(m, Sigma) on [0, 1]: Matérn-nu covariance (length scale, variance) and a mean function
    'zero', 'sine' (m = scale sin(pi t), smooth: in the Cameron-Martin space of the noise) or 'hat'
    (m = scale (1 - |2t - 1|), a kink: not in it)."""

    nu: float = NOISE_NU
    length_scale: float = NOISE_LENGTH_SCALE
    variance: float = NOISE_VARIANCE
    mean: str = "zero"
    mean_scale: float = 0.0

    def __post_init__(self):
        if self.mean not in ("zero", "sine", "hat"):
            raise ValueError(f"mean must be 'zero', 'sine' or 'hat', got {self.mean!r}")

    def mean_on(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if self.mean == "sine":
            return self.mean_scale * np.sin(np.pi * t)
        if self.mean == "hat":
            return self.mean_scale * (1 - np.abs(2 * t - 1))
        return np.zeros_like(t)

    def cov_on(self, t) -> np.ndarray:
        return matern_gram(np.asarray(t, dtype=float), nu=self.nu, length_scale=self.length_scale,
                           variance=self.variance)

    def sample(self, n: int, t_p: int, seed: int = 0) -> torch.Tensor:
        """n draws on the grid of size t_p, shape (n, t_p, 1), float32."""
        t = time_grid(t_p)
        L, _ = stable_cholesky(self.cov_on(t))
        z = np.random.default_rng(seed).standard_normal((int(n), t.size))
        return torch.tensor(self.mean_on(t)[None] + z @ L.T, dtype=torch.float32)[..., None]

    def relation_to_noise(self) -> tuple[bool, str]:
        """Whether N(m, Sigma) and the colored noise law N(0, C) are equivalent as measures on L^2[0, 1], and why
        (Feldman-Hájek; for Matérn laws of one smoothness on an interval: equal sigma^2 / l^{2 nu}, Zhang 2004)."""
        if self.nu != NOISE_NU:
            return False, f"Matérn-{self.nu:g} against Matérn-{NOISE_NU:g}: other smoothness, mutually singular"
        micro = self.variance / self.length_scale ** (2 * self.nu)
        if not math.isclose(micro, NOISE_VARIANCE / NOISE_LENGTH_SCALE ** (2 * NOISE_NU), rel_tol=1e-9):
            return False, "same smoothness, other sigma^2 / l^{2 nu}: mutually singular"
        if self.mean == "hat" and self.mean_scale != 0:
            return False, "the mean has a kink: not in the Cameron-Martin space, mutually singular"
        return True, "equivalent (same sigma^2 / l^{2 nu}; mean in the Cameron-Martin space)"


TARGETS: dict[str, GPLaw] = {
    "prior": GPLaw(),
    "matched": GPLaw(1.5, 0.15, (0.15 / 0.3) ** 3),
    "matched, sine mean": GPLaw(1.5, 0.15, (0.15 / 0.3) ** 3, "sine", 0.5),
    "sine mean": GPLaw(mean="sine", mean_scale=0.6),
    "hat mean": GPLaw(mean="hat", mean_scale=0.6),
    "rougher": GPLaw(0.5, 0.3, 0.5),
    "smoother": GPLaw(2.5, 0.3, 0.5),
}
MAIN_TARGET = "matched"


@dataclass(frozen=True)
class GPMixture:
    """The two-component mixture 1/2 N(+m, Sigma) + 1/2 N(-m, Sigma), (m, Sigma) those of `component`."""

    component: GPLaw = GPLaw(1.5, 0.15, (0.15 / 0.3) ** 3, "sine", 0.8)

    def sample(self, n: int, t_p: int, seed: int = 0) -> torch.Tensor:
        x = self.component.sample(n, t_p, seed)
        sign = torch.tensor(np.random.default_rng(seed + 1).choice([-1.0, 1.0], size=int(n)), dtype=torch.float32)
        m = torch.tensor(self.component.mean_on(time_grid(t_p)), dtype=torch.float32)[None, :, None]
        return x - m + sign[:, None, None] * m

    def mean_cov(self, t_p: int) -> tuple[np.ndarray, np.ndarray]:
        """Mean (0) and covariance Sigma + m m^T of the mixture on the grid of size t_p."""
        t = time_grid(t_p)
        m = self.component.mean_on(t)
        return np.zeros_like(m), self.component.cov_on(t) + np.outer(m, m)

    def denoiser(self, noise: GaussianNoise, schedule: NoiseSchedule) -> GaussianMixtureDenoiser:
        """The library's exact mixture denoiser (`diffusion.GaussianMixtureDenoiser`), any covariances."""
        t = time_grid(noise.t_p)
        m, S = self.component.mean_on(t), self.component.cov_on(t)
        return GaussianMixtureDenoiser(np.stack([m, -m]), np.stack([S, S]), [0.5, 0.5], noise, schedule)

    def eps(self, noise: GaussianNoise, schedule: NoiseSchedule) -> Callable:
        """The same exact denoiser, fast for a sampler: both components share S_t = a^2 Sigma + b^2 C, so
        eps*(x) = b C S_t^{-1}(x - a mbar(x)), mbar = sum_k r_k(x) m_k with responsibilities
        r_k ∝ exp(-(x - a m_k)^T S_t^{-1} (x - a m_k)/2), and S_t^{-1} is computed once per step (tested
        against `denoiser`)."""
        t = time_grid(noise.t_p)
        f64 = torch.float64
        C = noise.cov.to(f64)
        Sig, m = torch.tensor(self.component.cov_on(t)), torch.tensor(self.component.mean_on(t))
        ab = schedule.alphas_cumprod.to(f64)
        S = ab[:, None, None] * Sig + (1 - ab)[:, None, None] * C
        Sinv = torch.cholesky_inverse(torch.linalg.cholesky(S))
        means = torch.stack([m, -m])

        def eps(x, steps, cond=None):
            steps = schedule.check_steps(steps)
            xf = x.reshape(x.shape[0], -1).to(f64)
            out = torch.empty_like(xf)
            for s in torch.unique(steps).tolist():
                i = steps == s
                a, b = math.sqrt(float(ab[s])), math.sqrt(1 - float(ab[s]))
                r = xf[i][:, None, :] - a * means[None]                      # (B, 2, n)
                logits = -0.5 * torch.einsum("bki,ij,bkj->bk", r, Sinv[s], r)
                mbar = torch.softmax(logits, -1) @ means
                out[i] = b * (xf[i] - a * mbar) @ (Sinv[s] @ C)
            return out.reshape(x.shape).to(x.dtype)

        return eps


# --------------------------------------------------------------------------------------- exact affine laws
def exact_denoiser(law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule) -> Callable:
    """The exact eps-predictor of N(m, Sigma) data: E[eta | x_t] = b C S^{-1}(x_t - a m) (`GaussianDenoiser`,
    shifted by the mean), called as ``eps(x_t, t, cond)``."""
    t = time_grid(noise.t_p)
    den = GaussianDenoiser(law.cov_on(t), noise, schedule)
    m = torch.tensor(law.mean_on(t), dtype=torch.float64).view(1, -1, 1)

    def eps(x, steps, cond=None):
        a = schedule.alphas_cumprod[schedule.check_steps(steps)].sqrt().view(-1, 1, 1)
        return den((x.double() - a * m), steps).to(x.dtype)

    return eps


def exact_maps(law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule) -> tuple[torch.Tensor, torch.Tensor]:
    """(G, c) of `exact_denoiser` in closed form, for every step at once: G_t = b C S_t^{-1}, c_t = -G_t a m
    (what `affine_maps(exact_denoiser(...))` reads off, faster)."""
    grid = time_grid(noise.t_p)
    C = noise.cov.to(torch.float64)
    Sig = torch.tensor(law.cov_on(grid))
    m = torch.tensor(law.mean_on(grid))
    ab = schedule.alphas_cumprod
    S = ab[:, None, None] * Sig + (1 - ab)[:, None, None] * C
    G = (1 - ab).sqrt()[:, None, None] * torch.linalg.solve(S, C.expand_as(S)).transpose(1, 2)
    c = -(G @ m) * ab.sqrt()[:, None]
    return G, c


@torch.no_grad()
def affine_maps(eps_model: Callable, t_p: int, schedule: NoiseSchedule, chunk: int = 10,
                check: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """(G, c) with eps_model(x, t) = G[t] x + c[t] for every step t (float64, shapes (N, n, n) and (N, n)).

    Read off by evaluating the model at 0 and at the unit vectors (in float64 where the model allows it). With
    `check`, a random input must satisfy the affine form to 1e-5 relative, else ValueError (the model is not
    affine in x)."""
    n, N = int(t_p), schedule.num_train_timesteps
    X = torch.cat([torch.zeros(1, n), torch.eye(n)], 0).to(torch.float64)[..., None]  # (n+1, n, 1)
    G, c = torch.empty(N, n, n, dtype=torch.float64), torch.empty(N, n, dtype=torch.float64)
    for t0 in range(0, N, chunk):
        ts = list(range(t0, min(N, t0 + chunk)))
        xb = X.repeat(len(ts), 1, 1)
        tb = torch.tensor(ts).repeat_interleave(n + 1)
        out = eps_model(xb, tb, None).to(torch.float64).reshape(len(ts), n + 1, n)
        c[ts] = out[:, 0]
        G[ts] = (out[:, 1:] - out[:, :1]).transpose(1, 2)  # column j: the response to e_j
    if check:
        g = torch.Generator().manual_seed(0)
        x = torch.randn(4, n, 1, generator=g, dtype=torch.float64)
        t = torch.tensor([0, N // 3, 2 * N // 3, N - 1])
        got = eps_model(x, t, None).to(torch.float64)[..., 0]
        want = torch.einsum("bij,bj->bi", G[t], x[..., 0]) + c[t]
        err = float((got - want).abs().max() / want.abs().max().clamp_min(1e-12))
        if err > 1e-5:
            raise ValueError(f"the model is not affine in x (relative deviation {err:.2e}); its law is not Gaussian")
    return G, c


def sampler_law(G: torch.Tensor, c: torch.Tensor, noise: GaussianNoise, schedule: NoiseSchedule,
                reverse_noise: GaussianNoise | None = None) -> dict[str, torch.Tensor]:
    """Exact law of `ddpm_sample` driven by the affine predictor eps(x, t) = G[t] x + c[t], from x ~ N(0, C).

    Each step is x <- A_t x + u_t + sqrt(beta_tilde_t) L z, A_t = c0 (I - b G)/a + c1 I, u_t = -c0 b c / a
    (c0, c1 the posterior coefficients), so mean <- A mean + u, P <- A P A^T + beta_tilde C. Returns the output
    law ('mean', 'cov') and the law at the last noisy level 0, before the final denoising step ('mean0', 'cov0').
    With c = 0 the covariance is `diffusion.exact_output_covariance('ddpm', ...)` (tested)."""
    Cn = noise.cov.to(torch.float64)
    Cr = Cn if reverse_noise is None else reverse_noise.cov.to(torch.float64)
    n = Cn.shape[0]
    I = torch.eye(n, dtype=torch.float64)
    ab = schedule.alphas_cumprod
    mean, P = torch.zeros(n, dtype=torch.float64), Cn.clone()
    out = {}
    for t in range(schedule.num_train_timesteps - 1, -1, -1):
        a, b = math.sqrt(float(ab[t])), math.sqrt(1 - float(ab[t]))
        c0, c1 = float(schedule.posterior_coef_x0[t]), float(schedule.posterior_coef_xt[t])
        A = c0 * (I - b * G[t]) / a + c1 * I
        mean = A @ mean - c0 * b / a * c[t]
        P = A @ P @ A.T + (float(schedule.posterior_variance[t]) * Cr if t > 0 else 0.0)
        if t == 1:
            out["mean0"], out["cov0"] = mean.clone(), P.clone()
    out["mean"], out["cov"] = mean, 0.5 * (P + P.T)
    return out


def level_law(law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule, t: int) -> tuple[np.ndarray, np.ndarray]:
    """The forward (data) chain's law at step t: N(a m, a^2 Sigma + b^2 C), a^2 = abar_t."""
    grid = time_grid(noise.t_p)
    ab = float(schedule.alphas_cumprod[t])
    return math.sqrt(ab) * law.mean_on(grid), ab * law.cov_on(grid) + (1 - ab) * noise.cov.numpy()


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


# ---------------------------------------------------------------------------------------- the Girsanov bound
def _step_terms(G, c, law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule) -> dict[str, torch.Tensor]:
    """For every step t at once (float64 torch, batched over t): the model's error e(x) = eps_theta - eps* =
    D x + delta against the exact denoiser, in closed form under the forward law x_t ~ N(a m, S_t):
    'err_cm' = E||C^{-1/2} e||^2, 'err_mse' = E||e||^2; the exact denoiser's (irreducible) losses 'irr_cm',
    'irr_mse'; and M_t = C^{-1/2} Cov(x_0 | x_t) C^{-1/2} ('M', for the discretization term)."""
    grid = time_grid(noise.t_p)
    f64 = torch.float64
    C, L = noise.cov.to(f64), noise.L64
    Sig, m = torch.tensor(law.cov_on(grid), dtype=f64), torch.tensor(law.mean_on(grid), dtype=f64)
    n = grid.size
    ab = schedule.alphas_cumprod.to(f64)
    a, b = ab.sqrt()[:, None, None], (1 - ab).sqrt()[:, None, None]
    S = a**2 * Sig + b**2 * C                                       # (N, n, n)
    SinvC = torch.linalg.solve(S, C.expand_as(S))
    Gs = b * SinvC.transpose(1, 2)                                  # exact gain b C S^{-1}
    D = G.to(f64) - Gs
    am = a[..., 0] * m                                              # (N, n)
    e_mean = torch.einsum("tij,tj->ti", D + Gs, am) + c.to(f64)     # E e = D a m + c + Gs a m
    DS = D @ S @ D.transpose(1, 2)
    Li = lambda X: torch.linalg.solve_triangular(L, X, upper=False)
    W = Li(Li(DS).transpose(1, 2))                                  # L^{-1} D S D^T L^{-T}
    z = Li(e_mean[..., None])[..., 0]
    tr = lambda X: torch.diagonal(X, dim1=-2, dim2=-1).sum(-1)
    V = Sig - a**2 * Sig @ torch.linalg.solve(S, Sig.expand_as(S))  # Cov(x_0 | x_t)
    M = Li(Li(0.5 * (V + V.transpose(1, 2))).transpose(1, 2))
    b2 = b[:, 0, 0] ** 2
    return {"err_cm": tr(W) + (z**2).sum(-1), "err_mse": tr(DS) + (e_mean**2).sum(-1),
            "irr_cm": n - b2 * tr(SinvC), "irr_mse": tr(C) - b2 * tr(C @ SinvC), "M": 0.5 * (M + M.transpose(1, 2)),
            "n": n}


def model_losses(G, c, law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule) -> dict[str, float]:
    """The training losses of the affine predictor (G, c) on data `law` in closed form, per entry, t uniform:
    'cm' = E||L^{-1}(eps_theta - eta)||^2 / n and 'mse' = E||eps_theta - eta||^2 / n, each split into the excess
    over the exact denoiser ('excess_cm', 'excess_mse') and the irreducible part ('irreducible_cm', ...)."""
    r = _step_terms(G, c, law, noise, schedule)
    f = lambda k: float(r[k].mean()) / r["n"]
    return {"cm": f("err_cm") + f("irr_cm"), "mse": f("err_mse") + f("irr_mse"), "excess_cm": f("err_cm"),
            "excess_mse": f("err_mse"), "irreducible_cm": f("irr_cm"), "irreducible_mse": f("irr_mse")}


def girsanov_bound(G, c, law: GPLaw, noise: GaussianNoise, schedule: NoiseSchedule,
                   level0: dict | None = None) -> dict:
    """Both sides of the discrete Girsanov bound at the last noisy level 0 (module docstring), in closed form.

    'prior' = KL(q_{N-1} || N(0, C)); 'disc' = sum_t D_t, D_t = [tr M - log det(I + M)] / 2 with
    M = (c0^2 / beta_tilde) C^{-1/2} Cov(x_0 | x_t) C^{-1/2}; 'score' = 1/2 sum_t w_t E||C^{-1/2}(eps_theta - eps*)||^2;
    'bound' their sum; 'lhs' = KL(q_0 || p_0) of the sampler's exact level-0 law (from `sampler_law`, or pass
    `level0`); 'pinsker' = sqrt(bound / 2) >= TV(q_0, p_0). Per-step arrays 'w', 'disc_t', 'score_t' (t = 0, the
    final denoising step, is not part of the bound: 0 there)."""
    N = schedule.num_train_timesteps
    r = _step_terms(G, c, law, noise, schedule)
    c0 = schedule.posterior_coef_x0[1:].to(torch.float64)
    bt = schedule.posterior_variance[1:].to(torch.float64)
    ev = torch.linalg.eigvalsh((c0**2 / bt)[:, None, None] * r["M"][1:]).clamp_min(0)
    disc_t = np.concatenate([[0.0], (0.5 * (ev - torch.log1p(ev)).sum(-1)).numpy()])
    w = np.concatenate([[0.0], (schedule.betas[1:] / (schedule.alphas[1:] * (1 - schedule.alphas_cumprod_prev[1:])))
                        .numpy()])
    score_t = 0.5 * w * np.concatenate([[0.0], r["err_cm"][1:].numpy()])
    mN, SN = level_law(law, noise, schedule, N - 1)
    prior = gaussian_kl(SN, noise.cov.numpy(), mN, None)
    if level0 is None:
        level0 = sampler_law(G, c, noise, schedule)
    m0, S0 = level_law(law, noise, schedule, 0)
    lhs = gaussian_kl(S0, level0["cov0"].numpy(), m0, level0["mean0"].numpy())
    bound = prior + disc_t.sum() + score_t.sum()
    return {"prior": float(prior), "disc": float(disc_t.sum()), "score": float(score_t.sum()), "bound": float(bound),
            "lhs": float(lhs), "pinsker": float(min(1.0, math.sqrt(bound / 2))), "w": w, "disc_t": disc_t,
            "score_t": score_t}


# ------------------------------------------------------------------------------------------ the experiment
ARMS = {  # name: (forward and reverse noise, loss, what the network outputs)
    "white+MSE": ("white", "mse", "eta"),
    "colored+MSE": ("colored", "mse", "eta"),
    "colored+CM": ("colored", "cm", "eta"),
    "colored+CM-xi": ("colored", "cm", "xi"),
}


class XiOutput(nn.Module):
    """The xi-parameterization eta_hat = L xi_hat: the network predicts the white draw xi and the grid's Cholesky
    factor L of the colored noise colors it (with the CM loss, ||L^{-1}(L xi_hat - eta)||^2 = ||xi_hat - xi||^2).
    L is that of the input's grid, so the composite is defined on any grid, but xi_hat is a grid object."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond=None) -> torch.Tensor:
        return make_noise("colored", x.shape[-2]).color(self.net(x, t, cond))


@dataclass(frozen=True)
class ResolutionConfig(ExperimentConfig):
    """Sizes of chapter 06's experiment. The networks are `FNO1d`s: affine in x (``layers`` spectral layers,
    no activation) on the Gaussian target, so their samplers' laws are exact; with GELU on the mixture."""

    train_tp: int = 16
    sample_tps: tuple = (8, 16, 32, 64, 128)
    target: str = MAIN_TARGET
    ceiling_targets: tuple = tuple(TARGETS)
    arms: tuple = tuple(ARMS)
    width: int = 16
    modes: int = 8
    layers: int = 1
    mix_modes: bool = True
    time_dim: int = 32
    steps: int = 1500
    batch_size: int = 128
    lr: float = 1e-3
    n_train: int = 65536
    per_resolution: bool = True
    per_resolution_arms: tuple = ("white+MSE", "colored+CM", "colored+CM-xi")
    n_tv: int = 20000
    mixture_arms: tuple = ("white+MSE", "colored+CM")
    mixture_width: int = 32
    mixture_layers: int = 2
    mixture_steps: int = 2000
    mixture_samples: int = 1000
    n_paths: int = 4
    seed: int = 0
    SIZES: ClassVar[dict] = {
        "ci": dict(sample_tps=(8, 16, 32), steps=40, n_train=512, n_tv=2000, mixture_steps=40, mixture_samples=200,
                   mixture_arms=("colored+CM",)),
        "book": {},
        "full": dict(sample_tps=(8, 16, 32, 64, 128, 256), steps=6000, batch_size=256, mixture_steps=8000,
                     mixture_samples=4000, n_tv=100000),
        "paper": dict(sample_tps=(8, 16, 32, 64, 128, 256), width=64, modes=16, steps=50_000, batch_size=256,
                      lr=1e-3, n_train=100_000, mixture_width=128, mixture_layers=4, mixture_steps=100_000,
                      mixture_samples=10_000, n_tv=200_000),
    }


def make_model(cfg: ResolutionConfig, arm: str, affine: bool = True) -> nn.Module:
    """The arm's network: an `FNO1d` (affine or GELU), wrapped in `XiOutput` for a xi-parameterized arm."""
    if affine:
        net = FNO1d(1, cfg.width, cfg.modes, cfg.layers, cfg.time_dim, activation=None, mix_modes=cfg.mix_modes)
    else:
        net = FNO1d(1, cfg.mixture_width, cfg.modes, cfg.mixture_layers, cfg.time_dim, activation="gelu",
                    mix_modes=cfg.mix_modes)
    return XiOutput(net) if ARMS[arm][2] == "xi" else net


def train_arm(cfg: ResolutionConfig, arm: str, data: torch.Tensor, schedule: NoiseSchedule, seed: int,
              affine: bool = True, steps: int | None = None) -> tuple[nn.Module, list[float]]:
    """Train `arm` on `data` (n, t_p, 1) with the library's training loop (`training.train_denoiser`)."""
    kind, loss, _ = ARMS[arm]
    torch.manual_seed(seed)
    model = make_model(cfg, arm, affine)
    hist = train_denoiser(model, data, make_noise(kind, data.shape[1]), schedule, loss=loss,
                          steps=cfg.steps if steps is None else steps, batch_size=cfg.batch_size, lr=cfg.lr,
                          seed=seed, progress_desc=f"06 {arm} @ t_p={data.shape[1]}")
    return model.eval(), hist


def evaluate_affine(G, c, law: GPLaw, kind: str, schedule: NoiseSchedule, n_mc: int = 0, seed: int = 0) -> dict:
    """Every measurement of one affine sampler at one resolution: distances of its exact output law to the data
    ('kl_dm', 'tv', ...), the Girsanov bound ('g_*'), its losses ('loss_*'), the CM norm per entry of its samples
    and of the data under the colored C ('cm_model', 'cm_data'), and its mode variances ('modes', an array)."""
    n = G.shape[-1]
    nz = make_noise(kind, n, torch.float64)
    grid = time_grid(n)
    m, S = law.mean_on(grid), law.cov_on(grid)
    lw = sampler_law(G, c, nz, schedule)
    mu, P = lw["mean"].numpy(), lw["cov"].numpy()
    row = gaussian_distances(m, S, mu, P, n_mc=n_mc, seed=seed)
    g = girsanov_bound(G, c, law, nz, schedule, level0=lw)
    row.update({f"g_{k}": g[k] for k in ("prior", "disc", "score", "bound", "lhs", "pinsker")})
    row.update({f"loss_{k}": v for k, v in model_losses(G, c, law, nz, schedule).items()})
    cn = make_noise("colored", n, torch.float64)
    row["cm_model"], row["cm_data"] = cm_norm_per_entry(mu, P, cn), cm_norm_per_entry(m, S, cn)
    row["modes"] = mode_variances(P, mercer_spectrum(S, grid))
    return row


def model_maps(model: nn.Module, t_p: int, schedule: NoiseSchedule) -> tuple[torch.Tensor, torch.Tensor]:
    """`affine_maps` of a trained network, evaluated in float64 (a copy of the model)."""
    m64 = copy.deepcopy(model).double().eval()
    return affine_maps(m64, t_p, schedule)


def _sample_paths(eps_model, t_p: int, kind: str, schedule: NoiseSchedule, n: int, seed: int,
                  dtype=torch.float32) -> np.ndarray:
    """n DDPM samples (n, t_p) of `eps_model` with the arm's noise on the grid of size t_p."""
    g = torch.Generator().manual_seed(int(seed))
    x = ddpm_sample(eps_model, (int(n), int(t_p), 1), make_noise(kind, t_p, dtype), schedule, generator=g,
                    dtype=dtype)
    return x[..., 0].to(torch.float64).numpy()


def _cm_per_entry(x: np.ndarray) -> np.ndarray:
    """Discrete CM norm per grid point of each sample under the colored C: ||L^{-1} x||^2 / n."""
    nz = make_noise("colored", x.shape[1], torch.float64)
    return (nz.whiten(torch.as_tensor(x)[..., None]) ** 2).sum((-2, -1)).numpy() / x.shape[1]


def run_resolution(cfg: ResolutionConfig, refresh: bool = False) -> dict:
    """Chapter 06's experiment (cached). Keys, each an array over ``cfg.sample_tps`` unless stated:

    * ``ceiling/<target>/<noise>/<metric>``: the exact denoiser on the `TARGETS` laws of ``cfg.ceiling_targets``,
      white and colored noise:
      'kl_dm', 'kl_md', 'tv_low', 'tv_high', 'kl_prior' (KL(data || N(0, C)), the data law against the noise law),
      'kl0' (KL at level 0, before the final denoising step);
    * ``<series>/<metric>`` for the main target and series ``exact/<noise>`` (the ceiling), ``train<t>/<arm>``
      (trained at t_p = cfg.train_tp, sampled at every resolution) and ``atres/<arm>`` (trained and sampled at
      each resolution, ``cfg.per_resolution`` arms): every `evaluate_affine` metric (TV by Monte Carlo with 'tv_se');
      ``modes/<series>@<t_p>`` the mode variances and ``paths/<series>@<t_p>`` sample paths; ``loss/<arm>`` the
      training loss of each arm at cfg.train_tp;
    * ``mix/<series>/<metric>`` for the mixture: 'energy', 'energy_se' (L^2 energy distance to fresh data samples),
      'cm' (mean CM norm per entry) for ``exact``, ``data`` (a second data sample: the Monte Carlo floor) and the
      GELU FNOs ``train<t>/<arm>``; ``mixproj/<series>@<t_p>`` the coefficients <x, sqrt(2) sin(pi t)>.
    """

    def compute(work: Path) -> dict:
        sch = NoiseSchedule()
        tps = [int(n) for n in cfg.sample_tps]
        out: dict = {"sample_tps": np.array(tps)}
        nan = lambda: np.full(len(tps), np.nan)

        def store(series: str, i: int, row: dict) -> None:
            for k, v in row.items():
                if k == "modes":
                    out[f"modes/{series}@{tps[i]}"] = np.asarray(v)
                else:
                    out.setdefault(f"{series}/{k}", nan())[i] = v

        # 1. the ceiling on every target, white and colored noise (closed form)
        for name in cfg.ceiling_targets:
            law = TARGETS[name]
            for kind in ("white", "colored"):
                for i, n in enumerate(tps):
                    nz = make_noise(kind, n, torch.float64)
                    grid = time_grid(n)
                    m, S = law.mean_on(grid), law.cov_on(grid)
                    lw = sampler_law(*exact_maps(law, nz, sch), nz, sch)
                    d = gaussian_distances(m, S, lw["mean"].numpy(), lw["cov"].numpy())
                    m0, S0 = level_law(law, nz, sch, 0)
                    row = {k: d[k] for k in ("kl_dm", "kl_md", "tv_low", "tv_high")}
                    row["kl_prior"] = gaussian_kl(S, nz.cov.numpy(), m, None)
                    row["kl0"] = gaussian_kl(S0, lw["cov0"].numpy(), m0, lw["mean0"].numpy())
                    store(f"ceiling/{name}/{kind}", i, row)

        # 2. the main target: the exact denoiser with every measurement, then the trained arms
        law = TARGETS[cfg.target]
        for kind in ("white", "colored"):
            for i, n in enumerate(tps):
                G, c = exact_maps(law, make_noise(kind, n, torch.float64), sch)
                store(f"exact/{kind}", i, evaluate_affine(G, c, law, kind, sch, cfg.n_tv, seed=cfg.seed + n))
                out[f"paths/exact/{kind}@{n}"] = _sample_paths(exact_denoiser(law, make_noise(kind, n, torch.float64),
                                                                              sch), n, kind, sch, cfg.n_paths,
                                                               cfg.seed, torch.float64)
        for n in tps:
            out[f"paths/data@{n}"] = law.sample(cfg.n_paths, n, seed=cfg.seed + 1)[..., 0].double().numpy()
        data = {n: law.sample(cfg.n_train, n, seed=cfg.seed + 10 + n) for n in tps}
        train = f"train{cfg.train_tp}"
        for j, arm in enumerate(cfg.arms):
            kind = ARMS[arm][0]
            model, hist = train_arm(cfg, arm, data[cfg.train_tp], sch, seed=cfg.seed + j)
            artifacts.save_state_dict(model, work / f"{arm}@{cfg.train_tp}.pt")
            out[f"loss/{arm}"] = np.asarray(hist)
            for i, n in enumerate(tps):
                G, c = model_maps(model, n, sch)
                store(f"{train}/{arm}", i, evaluate_affine(G, c, law, kind, sch, cfg.n_tv, seed=cfg.seed + n))
                with torch.no_grad():
                    out[f"paths/{train}/{arm}@{n}"] = _sample_paths(model, n, kind, sch, cfg.n_paths, cfg.seed)
            if cfg.per_resolution and arm in cfg.per_resolution_arms:
                for i, n in enumerate(tps):
                    m_n = model if n == cfg.train_tp else train_arm(cfg, arm, data[n], sch, seed=cfg.seed + j)[0]
                    G, c = model_maps(m_n, n, sch)
                    store(f"atres/{arm}", i, evaluate_affine(G, c, law, kind, sch, cfg.n_tv, seed=cfg.seed + n))

        # 3. the mixture: exact sampler (Monte Carlo), GELU FNOs trained at train_tp, energy distances
        mix = GPMixture()
        M = int(cfg.mixture_samples)
        phi1 = lambda x: x @ (math.sqrt(2) * np.sin(np.pi * time_grid(x.shape[1])) * quadrature_weights(
            time_grid(x.shape[1])))
        samples: dict[str, dict[int, np.ndarray]] = {"exact": {}, "data": {}}
        for n in tps:
            samples["data"][n] = mix.sample(M, n, seed=cfg.seed + 2000 + n)[..., 0].double().numpy()
            samples["exact"][n] = _sample_paths(mix.eps(make_noise("colored", n, torch.float64), sch), n, "colored",
                                                sch, M, cfg.seed + 3000 + n, torch.float64)
        mix_data = mix.sample(cfg.n_train, cfg.train_tp, seed=cfg.seed + 4000)
        for j, arm in enumerate(cfg.mixture_arms):
            model, hist = train_arm(cfg, arm, mix_data, sch, seed=cfg.seed + 50 + j, affine=False,
                                    steps=cfg.mixture_steps)
            artifacts.save_state_dict(model, work / f"mixture_{arm}@{cfg.train_tp}.pt")
            out[f"mixloss/{arm}"] = np.asarray(hist)
            with torch.no_grad():
                samples[f"{train}/{arm}"] = {n: _sample_paths(model, n, ARMS[arm][0], sch, M, cfg.seed + 5000 + n)
                                             for n in tps}
        for i, n in enumerate(tps):
            ref = mix.sample(M, n, seed=cfg.seed + 6000 + n)[..., 0].double().numpy()
            for series, by_n in samples.items():
                x = by_n[n]
                ok = np.isfinite(x).all(1)
                e, se = energy_distance(x[ok], ref) if ok.sum() > 10 else (np.nan, np.nan)
                for k, v in (("energy", e), ("energy_se", se), ("cm", float(np.mean(_cm_per_entry(x[ok])))),
                             ("finite", float(ok.mean()))):
                    out.setdefault(f"mix/{series}/{k}", nan())[i] = v
                out[f"mixproj/{series}@{n}"] = phi1(x[ok])
                out[f"mixpaths/{series}@{n}"] = x[: cfg.n_paths]
        return out

    return artifacts.cached("resolution", cfg, compute, refresh=refresh)
