"""ConditionalUnet1D: the temporal U-Net denoiser of Diffusion Policy (Chi et al. 2023), in one file.

The network maps a noisy action chunk (B, T, C), the diffusion step t (B,) and a global condition (B, G) (the
flattened observation features) to the predicted noise (B, T, C). Architecture, as in Diffusion Policy:

* the step t is embedded sinusoidally (Vaswani et al. 2017) and passed through an MLP (dim -> 4 dim -> dim), then
  concatenated with the global condition: the *conditioning vector* c;
* residual blocks of two (Conv1d -> GroupNorm -> Mish) layers; between them c modulates the features by FiLM
  (Perez et al. 2018): a linear map of Mish(c) gives a per-channel scale and bias, h <- scale * h + bias;
* a U-Net over time: per level two residual blocks then a stride-2 Conv1d (not after the last level), two middle
  blocks, per level on the way up a skip concatenation, two blocks and a transposed-conv upsampling, and a final
  Conv1dBlock + 1x1 Conv1d back to C channels. As in the reference, the skip of the finest level is not used
  (the up path has one level fewer than the down path) -- kept so parameter counts match.

The step may be a float tensor: the sinusoidal embedding is smooth in t, which the Kolmogorov residual uses to
differentiate the network in continuous diffusion time (see `bkediff_minimal.residual`).
"""
from __future__ import annotations

import math

import torch
from torch import nn


def count_parameters(module: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable) scalar parameters of `module`."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


class SinusoidalPosEmb(nn.Module):
    """Sinusoidal embedding of a (B,) tensor of steps: [sin(t w_k), cos(t w_k)], w_k = 10000^{-k/(half-1)}."""

    def __init__(self, dim: int):
        super().__init__()
        if dim < 4 or dim % 2:
            raise ValueError(f"embedding dim must be an even integer >= 4, got {dim!r}")
        self.dim = dim

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / (half - 1))
        arg = t.to(freqs.dtype)[:, None] * freqs[None, :]
        return torch.cat([arg.sin(), arg.cos()], dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d (same padding) -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int = 8):
        super().__init__()
        if c_out % n_groups:
            raise ValueError(f"channels ({c_out}) must be divisible by n_groups ({n_groups})")
        self.block = nn.Sequential(nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
                                   nn.GroupNorm(n_groups, c_out), nn.Mish())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two Conv1dBlocks with FiLM conditioning between them and a (1x1-conv) residual connection.

    With ``cond_predict_scale`` (Diffusion Policy's setting) the condition gives scale and bias per channel,
    otherwise only a bias.
    """

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int = 5, n_groups: int = 8,
                 cond_predict_scale: bool = True):
        super().__init__()
        self.c_out, self.cond_predict_scale = c_out, cond_predict_scale
        self.conv1 = Conv1dBlock(c_in, c_out, kernel_size, n_groups)
        self.conv2 = Conv1dBlock(c_out, c_out, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out if cond_predict_scale else c_out))
        self.residual = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.conv1(x)
        e = self.film(cond)[..., None]  # (B, 2 c_out or c_out, 1): constant over time
        if self.cond_predict_scale:
            scale, bias = e[:, : self.c_out], e[:, self.c_out:]
            h = scale * h + bias
        else:
            h = h + e
        return self.conv2(h) + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """Diffusion Policy's 1-D temporal U-Net with FiLM conditioning.

    Parameters
    ----------
    input_dim
        action channels C.
    global_cond_dim
        size G of the global condition (flattened observations); 0 for an unconditional model.
    diffusion_step_embed_dim
        width of the step embedding (Diffusion Policy: 256 by default, 128 in its configs).
    down_dims
        channels per U-Net level (default (256, 512, 1024)); T must be divisible by 2^(levels-1).
    kernel_size
        temporal kernel (5).
    n_groups
        GroupNorm groups (8).
    cond_predict_scale
        FiLM with scale and bias (True, as Diffusion Policy's configs) or bias only.
    """

    def __init__(self, input_dim: int, global_cond_dim: int = 0, diffusion_step_embed_dim: int = 256,
                 down_dims=(256, 512, 1024), kernel_size: int = 5, n_groups: int = 8,
                 cond_predict_scale: bool = True):
        super().__init__()
        if int(input_dim) != input_dim or input_dim < 1:
            raise ValueError(f"input_dim must be an integer >= 1, got {input_dim!r}")
        if global_cond_dim is None:
            global_cond_dim = 0
        if int(global_cond_dim) != global_cond_dim or global_cond_dim < 0:
            raise ValueError(f"global_cond_dim must be an integer >= 0, got {global_cond_dim!r}")
        down_dims = tuple(int(d) for d in down_dims)
        if not down_dims or any(d % n_groups for d in down_dims):
            raise ValueError(f"down_dims must be non-empty and divisible by n_groups={n_groups}, got {down_dims}")
        if kernel_size % 2 == 0 or kernel_size < 1:
            raise ValueError(f"kernel_size must be an odd integer >= 1, got {kernel_size!r}")
        self.input_dim, self.global_cond_dim, self.down_dims = int(input_dim), int(global_cond_dim), down_dims
        dsed = int(diffusion_step_embed_dim)
        self.step_encoder = nn.Sequential(SinusoidalPosEmb(dsed), nn.Linear(dsed, 4 * dsed), nn.Mish(),
                                          nn.Linear(4 * dsed, dsed))
        cond_dim = dsed + self.global_cond_dim
        block = lambda ci, co: ConditionalResidualBlock1D(ci, co, cond_dim, kernel_size, n_groups, cond_predict_scale)

        dims = (self.input_dim,) + down_dims
        levels = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (ci, co) in enumerate(levels):
            last = i == len(levels) - 1
            self.down.append(nn.ModuleList([block(ci, co), block(co, co),
                                            nn.Conv1d(co, co, 3, stride=2, padding=1) if not last else nn.Identity()]))
        self.mid = nn.ModuleList([block(down_dims[-1], down_dims[-1]), block(down_dims[-1], down_dims[-1])])
        self.up = nn.ModuleList()
        for ci, co in reversed(levels[1:]):  # one level fewer than the down path, as in the reference
            self.up.append(nn.ModuleList([block(2 * co, ci), block(ci, ci),
                                          nn.ConvTranspose1d(ci, ci, 4, stride=2, padding=1)]))
        self.final = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
                                   nn.Conv1d(down_dims[0], self.input_dim, 1))

    def forward(self, sample: torch.Tensor, timestep, global_cond: torch.Tensor | None = None) -> torch.Tensor:
        """sample (B, T, C), timestep (B,) (int or float; a scalar is broadcast), global_cond (B, G) -> (B, T, C)."""
        if sample.ndim != 3 or sample.shape[-1] != self.input_dim:
            raise ValueError(f"sample must have shape (B, T, input_dim={self.input_dim}), got {tuple(sample.shape)}")
        B, T, _ = sample.shape
        factor = 2 ** (len(self.down_dims) - 1)
        if T % factor:
            raise ValueError(f"horizon T={T} must be divisible by 2^(len(down_dims)-1)={factor}")
        t = torch.as_tensor(timestep, device=sample.device)
        if t.ndim == 0:
            t = t.expand(B)
        if t.shape != (B,):
            raise ValueError(f"timestep must be a scalar or have shape (B={B},), got {tuple(t.shape)}")
        c = self.step_encoder(t)
        if self.global_cond_dim:
            if global_cond is None or global_cond.shape != (B, self.global_cond_dim):
                got = None if global_cond is None else tuple(global_cond.shape)
                raise ValueError(f"global_cond must have shape (B={B}, {self.global_cond_dim}), got {got}")
            c = torch.cat([c, global_cond.to(c.dtype)], dim=-1)
        elif global_cond is not None and global_cond.numel():
            raise ValueError("this model was built with global_cond_dim=0 but a global_cond was given")
        c = c.to(sample.dtype)

        x = sample.transpose(1, 2)  # (B, C, T): convolutions run over time
        skips = []
        for b1, b2, downsample in self.down:
            x = b2(b1(x, c), c)
            skips.append(x)
            x = downsample(x)
        for b in self.mid:
            x = b(x, c)
        for b1, b2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(b2(b1(x, c), c))
        return self.final(x).transpose(1, 2)
