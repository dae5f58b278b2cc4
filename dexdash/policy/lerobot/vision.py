"""LeRobot's image encoders at inference, in plain torch, built on dexdash's ResNet-18
(`dexdash.policy.nn.encoders.ResNet18`, torchvision's layout and parameter names).

- ACT: `act_backbone`, the ResNet-18 up to `layer4` with its children named as torchvision's
  (`conv1`, `bn1`, `layer1` ... `layer4`) and frozen BatchNorm (`FrozenBatchNorm2d`, no
  `num_batches_tracked`); `sinusoidal_2d`, the 2D sine position embedding of its feature map.
- diffusion: `RgbEncoder`, the centre crop of the image (torchvision's `CenterCrop`
  rounding), the ResNet-18 up to `layer4` as a Sequential (`backbone.0` ... `backbone.7`),
  BatchNorm swapped for GroupNorm of 16 channels a group where the config says so, LeRobot's
  spatial softmax (`pool.nets`, `pool.pos_grid`) and a linear layer with ReLU (`out`).

Only `resnet18` is built; the files check refuses other backbones.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from dexdash.policy.nn.encoders import ResNet18, ResNet18Conv, replace_bn_with_gn

__all__ = [
    "FrozenBatchNorm2d",
    "RgbEncoder",
    "SpatialSoftmax",
    "act_backbone",
    "center_crop",
    "sinusoidal_2d",
]

RESNET_CHANNELS = 512  # the ResNet-18's layer4


class FrozenBatchNorm2d(nn.Module):
    """BatchNorm with fixed statistics and affine parameters (all buffers), as torchvision's
    `ops.FrozenBatchNorm2d`: x * w / sqrt(var + eps) + (b - mean * w / sqrt(var + eps))."""

    def __init__(self, num_features: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        for name, fill in (("weight", 1.0), ("bias", 0.0), ("running_mean", 0.0)):
            self.register_buffer(name, torch.full((num_features,), fill))
        self.register_buffer("running_var", torch.ones(num_features))

    def forward(self, x: Tensor) -> Tensor:
        weight, bias, mean, var = (
            cast(Tensor, getattr(self, n)).reshape(1, -1, 1, 1)
            for n in ("weight", "bias", "running_mean", "running_var")
        )
        scale = weight * (var + self.eps).rsqrt()
        return x * scale + (bias - mean * scale)


def _freeze_batch_norm(module: nn.Module) -> nn.Module:
    """Swap every BatchNorm2d under `module` for a FrozenBatchNorm2d, in place."""
    for name, child in list(module.named_children()):
        if isinstance(child, nn.BatchNorm2d):
            setattr(module, name, FrozenBatchNorm2d(child.num_features))
        else:
            _freeze_batch_norm(child)
    return module


def act_backbone() -> nn.Sequential:
    """ACT's backbone: (B, 3, H, W) -> (B, 512, ceil(H / 32), ceil(W / 32))."""
    children = list(ResNet18().named_children())[:-2]  # no avgpool, no fc
    return cast(nn.Sequential, _freeze_batch_norm(nn.Sequential(OrderedDict(children))))


def sinusoidal_2d(feature_map: Tensor, dim: int) -> Tensor:
    """(1, 2 * dim, h, w) position embedding of a (B, C, h, w) map: per axis, positions
    1 .. n scaled to (0, 2 pi], sine and cosine interleaved over geometric frequencies;
    the y half first."""
    h, w = feature_map.shape[-2:]
    device = feature_map.device
    eps, two_pi = 1e-6, 2 * math.pi
    y = torch.arange(1, h + 1, dtype=torch.float32, device=device)[None, :, None].expand(1, h, w)
    x = torch.arange(1, w + 1, dtype=torch.float32, device=device)[None, None, :].expand(1, h, w)
    y = y / (h + eps) * two_pi
    x = x / (w + eps) * two_pi
    inverse_frequency = 10000 ** (
        2 * (torch.arange(dim, dtype=torch.float32, device=device) // 2) / dim
    )

    def embed(positions: Tensor) -> Tensor:
        angles = positions.unsqueeze(-1) / inverse_frequency  # (1, h, w, dim)
        return torch.stack((angles[..., 0::2].sin(), angles[..., 1::2].cos()), dim=-1).flatten(3)

    return torch.cat((embed(y), embed(x)), dim=3).permute(0, 3, 1, 2)


def center_crop(images: Tensor, height: int, width: int) -> Tensor:
    """The centre crop of (..., H, W) images, offsets rounded as torchvision's CenterCrop."""
    top = round((images.shape[-2] - height) / 2.0)
    left = round((images.shape[-1] - width) / 2.0)
    return images[..., top : top + height, left : left + width]


class SpatialSoftmax(nn.Module):
    """LeRobot's keypoint pooling: a 1x1 conv to `num_kp` maps, a softmax over each map, the
    expected (x, y) on a [-1, 1] grid (`pos_grid`, (h * w, 2)); (B, C, h, w) -> (B, K, 2)."""

    def __init__(self, channels: int, height: int, width: int, num_kp: int) -> None:
        super().__init__()
        self.nets = nn.Conv2d(channels, num_kp, kernel_size=1)
        self.num_kp, self.size = num_kp, height * width
        pos_x, pos_y = np.meshgrid(np.linspace(-1.0, 1.0, width), np.linspace(-1.0, 1.0, height))
        grid = np.stack([pos_x.reshape(-1), pos_y.reshape(-1)], axis=1)
        self.register_buffer("pos_grid", torch.from_numpy(grid).float())

    def forward(self, features: Tensor) -> Tensor:
        attention = functional.softmax(self.nets(features).reshape(-1, self.size), dim=-1)
        return (attention @ cast(Tensor, self.pos_grid)).view(-1, self.num_kp, 2)


class RgbEncoder(nn.Module):
    """Diffusion's image encoder: (B, 3, H, W) in normalised pixels -> (B, 2 * num_kp)."""

    def __init__(self, cfg: Mapping[str, Any], image_shape: tuple[int, ...]) -> None:
        super().__init__()
        crop = cfg.get("crop_shape")
        self.crop = None if crop is None else (int(crop[0]), int(crop[1]))
        height, width = self.crop or image_shape[1:]
        self.backbone = ResNet18Conv().nets
        if cfg.get("use_group_norm", True):
            replace_bn_with_gn(self.backbone)
        _, map_h, map_w = ResNet18Conv.output_shape((3, height, width))
        num_kp = int(cfg["spatial_softmax_num_keypoints"])
        self.pool = SpatialSoftmax(RESNET_CHANNELS, map_h, map_w, num_kp)
        self.feature_dim = 2 * num_kp
        self.out = nn.Linear(self.feature_dim, self.feature_dim)

    def forward(self, images: Tensor) -> Tensor:
        if self.crop is not None:
            images = center_crop(images, *self.crop)
        features = torch.flatten(self.pool(self.backbone(images)), start_dim=1)
        return functional.relu(self.out(features))
