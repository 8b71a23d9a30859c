"""Observation kinds of a PushT policy: the 5-number state, or camera frames with the agent's position.

A policy's `PolicySpec.obs` names its kind; everything else (the denoiser, the arms, training, sampling, the
evaluator) is shared. For ``'image'`` (the paper's setting, setup P15), one observation is gym-pusht's
``obs_type="pixels_agent_pos"``: ``{"pixels": (96, 96, 3) uint8, "agent_pos": (2,)}`` (`pusht.camera`), and a
history stacks each entry over the last obs_horizon steps, ``{"pixels": (T, 96, 96, 3), "agent_pos": (T, 2)}``.

`FrameHistory` is a batch of such histories as the network takes them (frames as uint8 (B, T, 3, H, W), the agent
positions normalized); `WindowFrames` serves the training windows' frames from one buffer of rendered frames,
indexed per window (each frame is stored once, not once per window that sees it), with the random crop.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..nets.vision import ResNet18Encoder, SmallCNNEncoder, crop_frames, crop_offsets
from .kinds import ENCODERS, ENV_OBS_TYPE, OBSERVATIONS

__all__ = ["ENCODERS", "ENV_OBS_TYPE", "OBSERVATIONS", "FrameHistory", "WindowFrames", "as_observations",
           "cat_observations", "make_encoder"]


ENCODER_CLASSES = {"small-cnn": SmallCNNEncoder, "resnet18": ResNet18Encoder}  # the classes of `kinds.ENCODERS`
assert tuple(ENCODER_CLASSES) == ENCODERS, "kinds.ENCODERS names exactly the encoders built here"


def make_encoder(name: str, feature_dim: int = 64) -> nn.Module:
    """The image encoder called `name` (one of `kinds.ENCODERS`), with `feature_dim` features per frame."""
    if name not in ENCODER_CLASSES:
        raise ValueError(f"encoder={name!r}; expected one of {ENCODERS}")
    return ENCODER_CLASSES[name](feature_dim)


@dataclass
class FrameHistory:
    """A batch of image histories: ``pixels`` (B, T, 3, H, W) uint8 and ``agent_pos`` (B, T, 2) normalized."""

    pixels: torch.Tensor
    agent_pos: torch.Tensor

    def __len__(self) -> int:
        return self.agent_pos.shape[0]

    def __getitem__(self, i) -> "FrameHistory":
        return FrameHistory(self.pixels[i], self.agent_pos[i])

    def to(self, device) -> "FrameHistory":
        return FrameHistory(self.pixels.to(device), self.agent_pos.to(device))

    @staticmethod
    def cat(parts: list["FrameHistory"]) -> "FrameHistory":
        return FrameHistory(torch.cat([p.pixels for p in parts]), torch.cat([p.agent_pos for p in parts]))


def as_observations(obs) -> torch.Tensor | FrameHistory:
    """Observation histories as the policy's batch types: a `FrameHistory` stays one, arrays become float32
    tensors."""
    return obs if isinstance(obs, FrameHistory) else torch.as_tensor(np.asarray(obs), dtype=torch.float32)


def cat_observations(parts: list) -> torch.Tensor | FrameHistory:
    """Concatenate batches of observations of one kind along the batch axis."""
    return FrameHistory.cat(parts) if isinstance(parts[0], FrameHistory) else torch.cat(parts)


class WindowFrames:
    """The image observations of a set of training windows, gathered per batch from one frame buffer.

    frames (N, H, W, 3) uint8: a frame per buffer row; rows (n, T): the buffer rows of each window's observation
    steps; agent_pos (n, T, 2): the normalized agent positions. ``batch(idx, generator)`` returns the
    `FrameHistory` of windows `idx`, each frame cropped to `crop` at a random offset from `generator` (training), or
    the whole frame when `generator` is None (the policy then takes the centre crop).
    """

    def __init__(self, frames: np.ndarray, rows: np.ndarray, agent_pos: torch.Tensor, crop: int):
        self.frames, self.rows, self.agent_pos, self.crop = frames, np.asarray(rows), agent_pos, int(crop)

    def __len__(self) -> int:
        return len(self.rows)

    def batch(self, idx, generator: torch.Generator | None = None, keep=None) -> FrameHistory:
        """The windows `idx`; with `keep`, only those rows of the batch, their crops drawn as for the whole batch
        (a data-parallel rank's shard crops as the single process would)."""
        idx = np.asarray(idx)
        offsets = None
        if generator is not None:
            h, w = self.frames.shape[1:3]
            offsets = crop_offsets(len(idx) * self.rows.shape[1], h, w, self.crop, generator)
            offsets = offsets.reshape(len(idx), self.rows.shape[1], 2)
        if keep is not None:  # a slice or an index array
            idx = idx[keep]
            offsets = None if offsets is None else offsets[keep]
        px = torch.from_numpy(np.ascontiguousarray(self.frames[self.rows[idx]])).permute(0, 1, 4, 2, 3)
        if offsets is not None:
            px = crop_frames(px, self.crop, offsets=offsets)
        return FrameHistory(px, self.agent_pos[torch.as_tensor(idx)])

    def __getitem__(self, idx) -> FrameHistory:
        return self.batch(idx)
