"""The data laws of chapter 06 on [0, 1] at any grid size: Gaussian processes equivalent and singular to the
colored noise law N(0, C), a two-component mixture, and the forward noise of each arm (docs/DESIGN.md,
"Mathematical conventions")."""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from ..diffusion import GaussianMixtureDenoiser, NoiseSchedule
from ..kernels import matern_gram, stable_cholesky, time_grid
from ..noise import GaussianNoise, NoiseSpec, noise_law

NOISE_NU, NOISE_LENGTH_SCALE, NOISE_VARIANCE = 1.5, 0.3, 1.0  # the colored noise C of every colored arm


@functools.lru_cache(maxsize=64)
def make_noise(kind: str, t_p: int, dtype: torch.dtype = torch.float32) -> GaussianNoise:
    """The forward noise of an arm on the grid of size t_p: 'white' (C = I) or 'colored' (Matérn-3/2, l = 0.3)."""
    return noise_law(NoiseSpec(kind, int(t_p), NOISE_LENGTH_SCALE, NOISE_VARIANCE, NOISE_NU), dtype)


# ------------------------------------------------------------------------------------------------ data laws
@dataclass(frozen=True)
class GPLaw:
    """A Gaussian process N(m, Sigma) on [0, 1]: Matérn-nu covariance (length scale, variance) and a mean function
    'zero', 'sine' (m = scale sin(pi t), smooth: in the Cameron-Martin space of the noise) or 'hat'
    (``m = scale (1 - |2t - 1|)``, a kink: not in it)."""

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


#: The target laws, by name.
#:
#: :meta hide-value:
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


