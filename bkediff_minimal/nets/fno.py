"""A Fourier neural operator on [0, 1]: a denoiser that accepts any grid of the interval.

Diffusion in function space needs a denoiser that is a map between *functions*, not between vectors of a fixed
length, so that a model trained on one grid can be evaluated on another (Kovachki et al. 2023; Li et al. 2021 for the
Fourier neural operator; Lim et al. 2023 and Kerrigan et al. 2023 use such networks for function-space diffusion).
This one works in the cosine basis of [0, 1],

    phi_0(t) = 1,  phi_k(t) = sqrt(2) cos(k pi t)  (k >= 1),    orthonormal in L^2[0, 1],

which, unlike the FFT's periodic basis, needs no periodic extension of a function on an interval with two ends
(the even extension of a function is continuous, so its cosine coefficients decay like those of a smooth
function). A spectral layer maps channels v(t) in R^w to

    (K v)(t) = sum_{k < modes} phi_k(t) R_k <v, phi_k>_{L^2},     <v, phi_k> ~ sum_i w_i v(t_i) phi_k(t_i),

with one learned w x w matrix R_k per retained mode and the trapezoid weights w_i of the grid
(`spectra.quadrature_weights`): the coefficients are quadratures of integrals, so they converge as the grid
refines and the layer computes (a quadrature of) the same operator on every grid. Each layer is
v <- act(gamma(s) * (K v + W v) + beta(s)) with a pointwise linear W and a FiLM modulation (gamma, beta) by an MLP
of the sinusoidal embedding of the diffusion step s; a pointwise lift (the value and the coordinate t) and
projection close the network. The pointwise parts commute with restriction to a subgrid, so on nested grids the
network computes the same function up to the quadrature error of the coefficients, O(h^2) for smooth inputs
(tests/test_resolution.py measures it).

``activation=None`` makes the network affine in its input x for every step (the step still enters nonlinearly,
through the FiLM MLP): for Gaussian data, whose exact denoiser is affine, a trained affine network keeps the
sampler's output Gaussian, so its law is computed exactly instead of estimated from samples
(`bkediff_minimal.resolution`).

On a grid of n points only modes k <= n - 2 are used (mode n - 1 is the grid's Nyquist mode, where the
trapezoid rule no longer integrates phi_k^2 correctly).
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ..spectra import quadrature_weights
from .conditional_unet1d import SinusoidalPosEmb


def cosine_basis(t, modes: int, dtype: torch.dtype = torch.float32, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """(synthesis, analysis) matrices of the cosine basis on the grid `t` of [0, 1]: ``phi`` (n, m) with
    phi[i, k] = phi_k(t_i), and ``phi.T * w`` (m, n), so that ``analysis @ f`` are the L^2 coefficients of f by
    the trapezoid rule. m = min(modes, n - 1): the grid's Nyquist mode and above are left out."""
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1 or t.size < 2 or np.any(np.diff(t) <= 0):
        raise ValueError(f"the grid must be a strictly increasing 1-D array with >= 2 points, got shape {t.shape}")
    if abs(t[0]) > 1e-12 or abs(t[-1] - 1) > 1e-12:
        raise ValueError(f"the grid must run from 0 to 1 (the operator is defined on [0, 1]), got [{t[0]}, {t[-1]}]")
    m = min(int(modes), t.size - 1)
    k = np.arange(m)
    phi = np.cos(np.pi * k[None, :] * t[:, None]) * np.where(k == 0, 1.0, math.sqrt(2.0))[None, :]
    w = quadrature_weights(t)
    syn = torch.tensor(phi, dtype=dtype, device=device)
    ana = torch.tensor((phi * w[:, None]).T, dtype=dtype, device=device)
    return syn, ana


class SpectralConv1d(nn.Module):
    """(K v)(t) = sum_{k < modes} phi_k(t) R_k <v, phi_k>: one learned (c_in, c_out) matrix per cosine mode.

    ``mix=True`` also couples the retained modes, (K v)(t) = sum_{j, k < modes} phi_j(t) R_jk <v, phi_k>: an
    integral operator with a smooth kernel sum phi_j(s) R_jk phi_k(t), still defined on any grid, that can represent
    what a multiplier cannot (the boundary layers of a covariance on an interval are not diagonal in any basis of
    cosines)."""

    def __init__(self, c_in: int, c_out: int, modes: int, mix: bool = False):
        super().__init__()
        if modes < 1:
            raise ValueError(f"modes must be >= 1, got {modes!r}")
        self.modes, self.mix = int(modes), bool(mix)
        shape = (self.modes, self.modes, c_in, c_out) if self.mix else (self.modes, c_in, c_out)
        scale = math.sqrt(c_in * (self.modes if self.mix else 1))
        self.weight = nn.Parameter(torch.randn(*shape) / scale)

    def forward(self, v: torch.Tensor, syn: torch.Tensor, ana: torch.Tensor) -> torch.Tensor:
        m = syn.shape[1]
        coef = torch.einsum("kn,bnc->bkc", ana, v)                  # (B, m, c_in): <v, phi_k>
        if self.mix:
            coef = torch.einsum("bkc,jkco->bjo", coef, self.weight[:m, :m])
        else:
            coef = torch.einsum("bkc,kco->bko", coef, self.weight[:m])  # R_k per mode
        return torch.einsum("nk,bko->bno", syn, coef)               # back to the grid


class FNO1d(nn.Module):
    """Fourier (cosine) neural operator eps_theta(x, s) for functions on [0, 1] sampled on any grid.

    Parameters: `channels` d of x (B, n, d); `width` hidden channels; `modes` retained cosine modes per layer;
    `layers` spectral layers; `time_dim` size of the step embedding; `activation` 'gelu' or None (affine in x);
    `coordinate` appends t to the lifted input (lets the network represent functions of position, e.g. a mean);
    `mix_modes` couples the retained modes in each spectral layer (`SpectralConv1d`).
    Called as ``model(x, s, cond=None, grid=None)``, with s the (B,) diffusion steps (integer or fractional) and
    the grid t_i = i/(n-1) unless `grid` is given.
    """

    def __init__(self, channels: int = 1, width: int = 32, modes: int = 8, layers: int = 3, time_dim: int = 32,
                 activation: str | None = "gelu", coordinate: bool = True, mix_modes: bool = False):
        super().__init__()
        if activation not in ("gelu", None):
            raise ValueError(f"activation must be 'gelu' or None, got {activation!r}")
        if int(layers) < 1 or int(width) < 1 or int(channels) < 1:
            raise ValueError(f"need layers, width, channels >= 1, got {layers!r}, {width!r}, {channels!r}")
        self.channels, self.width, self.modes, self.n_layers = int(channels), int(width), int(modes), int(layers)
        self.activation, self.coordinate = activation, bool(coordinate)
        self.lift = nn.Linear(self.channels + self.coordinate, self.width)
        self.spectral = nn.ModuleList([SpectralConv1d(self.width, self.width, self.modes, mix=mix_modes)
                                       for _ in range(layers)])
        self.pointwise = nn.ModuleList([nn.Linear(self.width, self.width) for _ in range(layers)])
        self.time_embedding = SinusoidalPosEmb(time_dim)
        self.time = nn.Sequential(nn.Linear(time_dim, 2 * time_dim), nn.Mish(),
                                  nn.Linear(2 * time_dim, 2 * self.width * self.n_layers))
        nn.init.zeros_(self.time[-1].weight), nn.init.zeros_(self.time[-1].bias)  # FiLM starts at the identity
        if activation is None:
            self.project = nn.Linear(self.width, self.channels)
        else:
            self.project = nn.Sequential(nn.Linear(self.width, 2 * self.width), nn.GELU(),
                                         nn.Linear(2 * self.width, self.channels))
        self._basis: dict = {}

    def basis(self, grid: torch.Tensor | np.ndarray | None, n: int, dtype, device):
        """The cosine (synthesis, analysis) pair of the grid, cached per uniform grid size."""
        if grid is None:
            key = (n, dtype, str(device))
            if key not in self._basis:
                self._basis[key] = cosine_basis(np.linspace(0.0, 1.0, n), self.modes, dtype, device)
            return self._basis[key]
        return cosine_basis(np.asarray(torch.as_tensor(grid).detach().cpu(), dtype=np.float64), self.modes, dtype,
                            device)

    def forward(self, x: torch.Tensor, s: torch.Tensor, cond=None, grid=None) -> torch.Tensor:
        if x.ndim != 3 or x.shape[-1] != self.channels:
            raise ValueError(f"x must have shape (B, n, channels={self.channels}), got {tuple(x.shape)}")
        B, n, _ = x.shape
        syn, ana = self.basis(grid, n, x.dtype, x.device)
        s = torch.as_tensor(s, device=x.device)
        s = s.expand(B) if s.ndim == 0 else s
        if s.shape != (B,):
            raise ValueError(f"s must have shape (B={B},), got {tuple(s.shape)}")
        h = x
        if self.coordinate:
            coord = (torch.linspace(0.0, 1.0, n, dtype=x.dtype, device=x.device) if grid is None
                     else torch.as_tensor(grid, dtype=x.dtype, device=x.device))
            h = torch.cat([h, coord.view(1, n, 1).expand(B, n, 1)], dim=-1)
        h = self.lift(h)
        emb = self.time_embedding(s).to(self.time[0].weight.dtype)
        film = self.time(emb).to(x.dtype).view(B, self.n_layers, 2, self.width)
        for i, (K, W) in enumerate(zip(self.spectral, self.pointwise)):
            h = (1 + film[:, i, 0, None, :]) * (K(h, syn, ana) + W(h)) + film[:, i, 1, None, :]
            if self.activation == "gelu":
                h = torch.nn.functional.gelu(h)
        return self.project(h)
