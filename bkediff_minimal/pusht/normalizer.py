"""Min-max normalization of observations and actions to [-1, 1] (Diffusion Policy's ``LinearNormalizer``, 'limits')."""
from __future__ import annotations

import numpy as np
import torch
from numpy.typing import ArrayLike
from torch import nn


class MinMaxNormalizer(nn.Module):
    """Per-dimension affine map of [min, max] onto [-1, 1] (Diffusion Policy's ``LinearNormalizer``, 'limits').

    A dimension whose range is below `range_eps` (constant in the data) is only centred: scale 1 there, as DP
    does, so it never divides by ~0. Ranges are buffers, so they travel with the policy's state dict.
    """

    def __init__(self, dim: int, range_eps: float = 1e-4):
        super().__init__()
        self.dim, self.range_eps = int(dim), float(range_eps)
        self.register_buffer("lo", torch.full((self.dim,), -1.0, dtype=torch.float32))
        self.register_buffer("hi", torch.full((self.dim,), 1.0, dtype=torch.float32))

    def fit(self, data: ArrayLike) -> "MinMaxNormalizer":
        x = torch.as_tensor(np.asarray(data), dtype=torch.float64).reshape(-1, self.dim)
        if x.shape[0] == 0:
            raise ValueError("cannot fit a normalizer on an empty array")
        if not torch.isfinite(x).all():
            raise ValueError("data for the normalizer contains NaN or inf")
        self.lo.copy_(x.min(0).values.float())
        self.hi.copy_(x.max(0).values.float())
        return self

    def _scale_offset(self):
        rng = self.hi - self.lo
        ok = rng >= self.range_eps
        scale = torch.where(ok, 2.0 / torch.where(ok, rng, torch.ones_like(rng)), torch.ones_like(rng))
        offset = torch.where(ok, -1.0 - scale * self.lo, -(self.hi + self.lo) / 2)
        return scale, offset

    def normalize(self, x: ArrayLike) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=torch.float32)
        if x.shape[-1] != self.dim:
            raise ValueError(f"last axis must have size {self.dim}, got shape {tuple(x.shape)}")
        scale, offset = self._scale_offset()
        return x * scale + offset

    def unnormalize(self, y: ArrayLike) -> torch.Tensor:
        y = torch.as_tensor(y, dtype=torch.float32)
        if y.shape[-1] != self.dim:
            raise ValueError(f"last axis must have size {self.dim}, got shape {tuple(y.shape)}")
        scale, offset = self._scale_offset()
        return (y - offset) / scale
