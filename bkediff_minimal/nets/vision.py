"""Image encoders of vision PushT: frames to a feature vector, trained end to end with the denoiser.

Both encoders end in a **spatial softmax** (Levine et al. 2016, as Diffusion Policy and LeRobot use it): a 1 x 1
convolution makes K keypoint maps, each map is turned into a probability over the pixels by a softmax, and its
expected image coordinates (x, y in [-1, 1]) are the keypoint; the 2K coordinates pass a linear layer and a ReLU
to the feature vector (LeRobot's ``DiffusionRgbEncoder``).

* `ResNet18Encoder`: ResNet-18 (He et al. 2016) in torchvision's layout (same module names and shapes, so
  torchvision's ``resnet18`` state dict loads into it once its BatchNorm is replaced), with every BatchNorm
  replaced by GroupNorm of ``channels // 16`` groups (Diffusion Policy's ``replace_bn_with_gn``: batch statistics
  and an EMA of the weights do not mix), and the average pool and classifier replaced by the spatial softmax.
  Randomly initialized (no download at run time; the paper's setup P15). Written here rather than taken from
  torchvision because torchvision's PyPI build for torch 2.13 needs torch's CUDA libraries and does not load beside
  the CPU build this project installs (docs/decisions/0004-vision-encoders.md); `tests/test_vision.py` checks the
  parameter count against torchvision's published 11,689,512 for ``resnet18`` (with its 1000-class head).
* `SmallCNNEncoder`: four 3 x 3 convolutions with GroupNorm and ReLU (16, 32, 64, 64 channels, strides 2, 2, 2,
  1: an 11 x 11 map of an 84-pixel crop), the spatial softmax and the same head: 67k parameters, for the 2-core
  profiles: of the widths and strides `benchmarks/vision_throughput.py` compares, it trains the most samples per
  second (several times those of strides 2, 2, 1, 1 with 32-64-64-64 channels).

`ImageConditionedUnet` joins an encoder and the ConditionalUnet1D into one denoiser of image histories.
`crop_frames` is the augmentation: a random crop (84 of 96 pixels) per sample in training, the centre crop in
evaluation, as Diffusion Policy's ``crop_shape=(84, 84)``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .conditional_unet1d import ConditionalUnet1D


class SpatialSoftmax(nn.Module):
    """Keypoints of a feature map: (B, C, H, W) -> (B, 2K), the expected (x, y) in [-1, 1] of K softmax maps."""

    def __init__(self, in_channels: int, num_keypoints: int = 32):
        super().__init__()
        # no bias: a constant added to a map is removed by its softmax, so a bias would be a parameter without a
        # gradient (round-off only, which Adam's normalized step would turn into lr-sized random walks)
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, kernel_size=1, bias=False)
        self.num_keypoints = int(num_keypoints)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, _, h, w = x.shape
        logits = self.keypoints(x).flatten(2)  # (B, K, H W)
        attn = torch.softmax(logits, dim=-1)
        ys = torch.linspace(-1.0, 1.0, h, dtype=x.dtype, device=x.device)
        xs = torch.linspace(-1.0, 1.0, w, dtype=x.dtype, device=x.device)
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        grid = torch.stack([gx.reshape(-1), gy.reshape(-1)], dim=-1)  # (H W, 2): x then y, as image coordinates
        return (attn @ grid).reshape(b, 2 * self.num_keypoints)


def _gn(channels: int) -> nn.GroupNorm:
    """Diffusion Policy's replacement of BatchNorm: GroupNorm with 16 channels per group."""
    return nn.GroupNorm(max(1, channels // 16), channels)


class _BasicBlock(nn.Module):
    """ResNet's basic block (two 3 x 3 convolutions and the identity or a 1 x 1 projection), torchvision's names."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = _gn(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = _gn(cout)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _gn(cout))
                           if stride != 1 or cin != cout else None)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return F.relu(out + (x if self.downsample is None else self.downsample(x)))


class _KeypointHead(nn.Module):
    """Spatial softmax, then Linear(2K, feature_dim) and ReLU."""

    def __init__(self, in_channels: int, num_keypoints: int, feature_dim: int):
        super().__init__()
        self.pool = SpatialSoftmax(in_channels, num_keypoints)
        self.out = nn.Linear(2 * num_keypoints, feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(self.out(self.pool(x)))


class ResNet18Encoder(nn.Module):
    """ResNet-18 with GroupNorm and a spatial-softmax head: (B, 3, H, W) in [0, 1] -> (B, feature_dim)."""

    def __init__(self, feature_dim: int = 64, num_keypoints: int = 32):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = _gn(64)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        widths, cin, layers = (64, 128, 256, 512), 64, []
        for i, w in enumerate(widths):
            layers.append(nn.Sequential(_BasicBlock(cin, w, 1 if i == 0 else 2), _BasicBlock(w, w)))
            cin = w
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        self.head = _KeypointHead(512, num_keypoints, feature_dim)
        self.feature_dim = int(feature_dim)

    def trunk(self, x: torch.Tensor) -> torch.Tensor:
        """The convolutional trunk (torchvision's resnet18 up to layer4): (B, 512, H/32, W/32)."""
        x = self.maxpool(F.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(x))


class SmallCNNEncoder(nn.Module):
    """3 x 3 convolutions with GroupNorm and ReLU (default 16, 32, 64, 64 channels at strides 2, 2, 2, 1), and the
    spatial-softmax head: (B, 3, H, W) in [0, 1] -> (B, feature_dim)."""

    def __init__(self, feature_dim: int = 64, num_keypoints: int = 32, widths: tuple = (16, 32, 64, 64),
                 strides: tuple = (2, 2, 2, 1)):
        super().__init__()
        if len(widths) != len(strides):
            raise ValueError(f"widths {widths} and strides {strides} must have the same length")
        layers, cin = [], 3
        for w, s in zip(widths, strides):
            layers += [nn.Conv2d(cin, w, 3, s, 1), _gn(w), nn.ReLU()]
            cin = w
        self.trunk = nn.Sequential(*layers)
        self.head = _KeypointHead(cin, num_keypoints, feature_dim)
        self.feature_dim = int(feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(x))


def crop_offsets(n: int, height: int, width: int, size: int, generator: torch.Generator) -> torch.Tensor:
    """(n, 2) random (top, left) offsets of `size` crops in height x width frames, drawn from `generator`."""
    top = torch.randint(0, height - size + 1, (n,), generator=generator)
    left = torch.randint(0, width - size + 1, (n,), generator=generator)
    return torch.stack([top, left], dim=1)


def crop_frames(frames: torch.Tensor, size: int, generator: torch.Generator | None = None,
                offsets: torch.Tensor | None = None) -> torch.Tensor:
    """Square crops of side `size` of frames (..., C, H, W): at a random offset per frame drawn from `generator`
    (training), at the given (n, 2) `offsets` (one per frame, `crop_offsets`), or the centre crop when neither is
    given (evaluation)."""
    *lead, c, h, w = frames.shape
    if not 1 <= size <= min(h, w):
        raise ValueError(f"crop size must lie in [1, {min(h, w)}] for {h} x {w} frames, got {size}")
    if generator is None and offsets is None:
        top, left = (h - size) // 2, (w - size) // 2
        return frames[..., top:top + size, left:left + size]
    flat = frames.reshape(-1, c, h, w)
    n = flat.shape[0]
    offsets = crop_offsets(n, h, w, size, generator) if offsets is None else offsets.reshape(n, 2)
    rows = (offsets[:, :1] + torch.arange(size))[:, None, :, None]  # (n, 1, size, 1)
    cols = (offsets[:, 1:] + torch.arange(size))[:, None, None, :]  # (n, 1, 1, size)
    out = flat[torch.arange(n)[:, None, None, None], torch.arange(c)[None, :, None, None], rows, cols]
    return out.reshape(*lead, c, size, size)


class ImageConditionedUnet(nn.Module):
    """The denoiser of an image policy: an encoder of each frame (`nets.vision`) and the ConditionalUnet1D, one
    module, so that the optimizer, the EMA and data-parallel training see both (the encoder trains end to end).

    ``forward(x, t, pixels, agent_pos)``: pixels (B, T, 3, s, s) float in [0, 1] (frames wider than the crop are
    centre-cropped), agent_pos (B, T, 2) normalized; the global condition is the T frames' features and agent
    positions, concatenated (B, T (feature_dim + 2)). `encode` computes it once per action chunk for the sampler.
    """

    def __init__(self, unet: ConditionalUnet1D, encoder: nn.Module, crop_size: int):
        super().__init__()
        self.unet, self.encoder, self.crop_size = unet, encoder, int(crop_size)

    def encode(self, pixels: torch.Tensor, agent_pos: torch.Tensor) -> torch.Tensor:
        if pixels.shape[-1] != self.crop_size:
            pixels = crop_frames(pixels, self.crop_size)  # the centre crop (training crops before the call)
        b, t = pixels.shape[:2]
        # channels-last: oneDNN's faster convolution layout on CPUs (benchmarks/vision_throughput.py)
        x = pixels.reshape(b * t, *pixels.shape[2:]).contiguous(memory_format=torch.channels_last)
        feats = self.encoder(x).reshape(b, t, -1)
        return torch.cat([feats, agent_pos.to(feats.dtype)], dim=-1).reshape(b, -1)

    def forward(self, x: torch.Tensor, t: torch.Tensor, pixels: torch.Tensor, agent_pos: torch.Tensor):
        return self.unet(x, t, self.encode(pixels, agent_pos))
