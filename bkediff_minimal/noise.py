"""Gaussian forward and reverse noise: white (standard DDPM) and colored (substitutions I and III).

A noise object fixes the covariance C of one noise draw over the t_p time points of a trajectory; channels
(action dimensions, stations) are independent, C = K (x) I (docs/DESIGN.md, "Mathematical conventions"). With
the lower Cholesky factor L of C = K + jitter I, a colored draw is eta = L xi with xi ~ N(0, I) (substitution I in
the forward process and substitution III in the reverse sampler), and `whiten` computes L^{-1} x by a triangular
solve (the precision weighting of substitution II; never an explicit inverse). `WhiteNoise` is the same interface
with L = I, so a training loop or sampler switches between the paper's arms by swapping the object.

Tensors are laid out (..., t_p, channels): the time axis is -2, as in Diffusion Policy's (B, T, action_dim).

Every part of the library builds its noise law from a `NoiseSpec` through `noise_law`; `COVARIANCES` maps each
family's name to its constructor, so a new covariance is one entry there (and its test).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from .errors import UserError
from .kernels import matern_gram, stable_cholesky, time_grid


class GaussianNoise:
    """Noise N(0, L L^T) along the time axis, independent across channels.

    Parameters
    ----------
    L
        lower-triangular (t_p, t_p) factor of the covariance (float64 array or tensor).
    jitter
        what was added to the diagonal of K before factoring (reported, 0 for white noise).
    name
        a label for figures and logs.
    """

    def __init__(self, L, jitter: float = 0.0, name: str = "noise", dtype: torch.dtype = torch.float32):
        L64 = torch.as_tensor(np.asarray(L, dtype=np.float64))
        if L64.ndim != 2 or L64.shape[0] != L64.shape[1]:
            raise ValueError(f"L must be a square matrix, got shape {tuple(L64.shape)}")
        if not bool(torch.isfinite(L64).all()):
            raise UserError("the noise factor L is not finite", "L", L64.numpy(), "finite entries")
        if not torch.allclose(L64, torch.tril(L64)):
            raise ValueError("L must be lower triangular (a Cholesky factor)")
        d = torch.diagonal(L64).abs()
        if not float(d.min()) > 1e-12 * float(d.max()):  # singular: `whiten` would divide by ~0
            raise UserError("the noise factor L is singular", "min |diag(L)|", float(d.min()),
                            f"every |L_ii| > 1e-12 max |L_ii| (max {float(d.max()):.3g})")
        self.name = name
        self.jitter = float(jitter)
        self.dtype = dtype
        self.L64 = L64
        self.L = L64.to(dtype)

    @property
    def t_p(self) -> int:
        return self.L.shape[0]

    @property
    def cov(self) -> torch.Tensor:
        """The covariance C = L L^T (float64) of one draw along time, K + jitter I for colored noise."""
        return self.L64 @ self.L64.T

    def _check(self, x: torch.Tensor, what: str) -> None:
        if x.ndim < 2 or x.shape[-2] != self.t_p:
            raise ValueError(f"{what} must have shape (..., t_p={self.t_p}, channels), got {tuple(x.shape)}")

    def _L_for(self, x: torch.Tensor) -> torch.Tensor:
        return self.L64 if x.dtype == torch.float64 else self.L.to(device=x.device, dtype=x.dtype)

    def color(self, xi: torch.Tensor) -> torch.Tensor:
        """L xi along the time axis: white draws xi ~ N(0, I) become draws of N(0, C)."""
        self._check(xi, "xi")
        return torch.matmul(self._L_for(xi), xi)

    def whiten(self, x: torch.Tensor) -> torch.Tensor:
        """L^{-1} x along the time axis, by a triangular solve."""
        self._check(x, "x")
        L = self._L_for(x)
        # one solve with all batch columns side by side: (t_p, B*d) is ~2x faster than a batched solve
        cols = x.movedim(-2, 0).reshape(self.t_p, -1)
        out = torch.linalg.solve_triangular(L, cols, upper=False)
        return out.reshape(x.movedim(-2, 0).shape).movedim(0, -2)

    def sample(self, shape, generator=None, device=None) -> torch.Tensor:
        """A draw of shape (..., t_p, channels) from N(0, C (x) I).

        `generator` is one `torch.Generator`, or a list of them, one per row of the leading (batch) axis: row i is
        then drawn from generator i alone, exactly the numbers a batch of one would draw from it (so B episodes
        sampled in one batch see the same noise as each sampled on its own).
        """
        shape = tuple(shape)
        if len(shape) < 2 or shape[-2] != self.t_p:
            raise ValueError(f"shape must be (..., t_p={self.t_p}, channels), got {shape}")
        if isinstance(generator, (list, tuple)):
            if len(shape) < 3 or shape[0] != len(generator):
                raise ValueError(f"a list of {len(generator)} generators needs shape ({len(generator)}, ..., t_p, "
                                 f"channels), got {shape}")
            xi = torch.stack([torch.randn(shape[1:], generator=g, dtype=self.dtype, device=device)
                              for g in generator])
        else:
            xi = torch.randn(shape, generator=generator, dtype=self.dtype, device=device)
        return self.color(xi)

    def to(self, dtype: torch.dtype) -> "GaussianNoise":
        """The same noise with samples in another dtype (the factor itself stays float64-exact)."""
        out = object.__new__(type(self))
        out.__dict__.update(self.__dict__)
        out.dtype, out.L = dtype, self.L64.to(dtype)
        return out

    def __repr__(self) -> str:
        return f"{type(self).__name__}(t_p={self.t_p}, name={self.name!r}, jitter={self.jitter:.3g})"


class WhiteNoise(GaussianNoise):
    """Standard DDPM noise: C = I (the finite-dimensional baseline)."""

    def __init__(self, t_p: int, dtype: torch.dtype = torch.float32):
        super().__init__(np.eye(int(t_p)), jitter=0.0, name="white", dtype=dtype)

    def color(self, xi: torch.Tensor) -> torch.Tensor:
        self._check(xi, "xi")
        return xi

    def whiten(self, x: torch.Tensor) -> torch.Tensor:
        self._check(x, "x")
        return x


class ColoredNoise(GaussianNoise):
    """Matérn-colored noise on the grid t_i = i/(t_p - 1): C = K + jitter I, ``K_ij = k_nu(|t_i - t_j|)``.

    `K` is the Gram matrix (float64 numpy), `t` the grid, `jitter` the smallest diagonal shift that let K factor.
    """

    def __init__(
        self,
        t_p: int,
        length_scale: float = 0.3,
        variance: float = 1.0,
        nu: float = 1.5,
        max_jitter: float = 1e-2,
        dtype: torch.dtype = torch.float32,
    ):
        self.t = time_grid(t_p)
        self.K = matern_gram(self.t, nu=nu, length_scale=length_scale, variance=variance)
        L, jitter = stable_cholesky(self.K, max_jitter=max_jitter, name=f"Matern-{nu:g} Gram matrix (t_p={t_p})")
        self.length_scale, self.variance, self.nu = float(length_scale), float(variance), float(nu)
        super().__init__(L, jitter=jitter, name=f"matern{nu:g}(l={length_scale:g})", dtype=dtype)


@dataclass(frozen=True)
class NoiseSpec:
    """A noise law on the grid of `t_p` points: the covariance family `kind` (a key of `COVARIANCES`: 'white', C = I;
    'colored', the Matérn-nu Gram matrix of `length_scale` and `variance`) and its parameters."""

    kind: str
    t_p: int
    length_scale: float = 0.3
    variance: float = 1.0
    nu: float = 1.5


# each covariance family, by name: spec and dtype -> the noise law
COVARIANCES: dict[str, Callable[[NoiseSpec, torch.dtype], GaussianNoise]] = {
    "white": lambda s, dtype: WhiteNoise(int(s.t_p), dtype=dtype),
    "colored": lambda s, dtype: ColoredNoise(int(s.t_p), length_scale=s.length_scale, variance=s.variance, nu=s.nu,
                                             dtype=dtype),
}


def noise_law(spec: NoiseSpec, dtype: torch.dtype = torch.float32) -> GaussianNoise:
    """The noise law of `spec` (`COVARIANCES[spec.kind]`)."""
    if spec.kind not in COVARIANCES:
        raise ValueError(f"noise kind must be one of {tuple(COVARIANCES)}, got {spec.kind!r}")
    return COVARIANCES[spec.kind](spec, dtype)
