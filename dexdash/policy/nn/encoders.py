"""Observation encoders with the parameter names of the code that trains them.

- `ResNet18`: torchvision's ResNet-18 (`conv1`, `bn1`, `layer1`..`layer4`, `fc`), written
  here because torchvision cannot be relied on; its state dict is torchvision's, so
  torchvision weights load into it.
- `ResNet18Conv`: robomimic's backbone, the ResNet-18 without its pooling and `fc`
  (`nets.0` .. `nets.7`), `conv1` replaced for inputs of other than 3 channels.
- `SpatialSoftmax`: robomimic's keypoint pooling (a 1x1 conv to `num_kp` maps, a softmax
  over each map, the expected x and y in [-1, 1]); `SpatialMeanPool`.
- `VisualCore`: backbone, pool, flatten, linear (`nets.0` .. `nets.3`, with `backbone` and
  `pool` the same modules under their own names, as robomimic registers them).
- `CropRandomizer`: random crops when training, the centre crop at evaluation.
- `PointNet`: DexCap's point-cloud encoder.
- `replace_bn_with_gn`: robomimic's diffusion policy's swap of every BatchNorm2d for a
  GroupNorm of 16 channels a group.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, cast

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

__all__ = [
    "GN_FEATURES_PER_GROUP",
    "CropRandomizer",
    "PointNet",
    "ResNet18",
    "ResNet18Conv",
    "SpatialMeanPool",
    "SpatialSoftmax",
    "VisualCore",
    "center_crop",
    "replace_bn_with_gn",
]

GN_FEATURES_PER_GROUP = 16  # robomimic's diffusion policy: GroupNorm(C // 16, C)


class BasicBlock(nn.Module):
    """torchvision's ResNet BasicBlock: two 3x3 convs with BatchNorm, and a shortcut."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample: nn.Module | None = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(
                nn.Conv2d(inplanes, planes, 1, stride=stride, bias=False), nn.BatchNorm2d(planes)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """torchvision's `resnet18()` (same children, same names, same initial layout)."""

    def __init__(self, num_classes: int = 1000) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 2), BasicBlock(512, 512))
        self.avgpool = nn.AdaptiveAvgPool2d((1, 1))
        self.fc = nn.Linear(512, num_classes)
        # torchvision's initialisation: He-normal convs, unit BatchNorm.
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        x = self.layer4(self.layer3(self.layer2(self.layer1(x))))
        return self.fc(torch.flatten(self.avgpool(x), 1))


class ResNet18Conv(nn.Module):
    """robomimic's `ResNet18Conv`: ResNet-18 up to `layer4`, (B, C, H, W) -> (B, 512, h, w)."""

    def __init__(self, input_channel: int = 3) -> None:
        super().__init__()
        net = ResNet18()
        if input_channel != 3:
            net.conv1 = nn.Conv2d(input_channel, 64, 7, stride=2, padding=3, bias=False)
        self.input_channel = input_channel
        self.nets = nn.Sequential(*list(net.children())[:-2])

    @staticmethod
    def output_shape(input_shape: Sequence[int]) -> list[int]:
        """(C, H, W) -> (512, ceil(H / 32), ceil(W / 32))."""
        return [512, math.ceil(input_shape[1] / 32), math.ceil(input_shape[2] / 32)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nets(x)


class SpatialSoftmax(nn.Module):
    """robomimic's `SpatialSoftmax` at evaluation: (B, C, H, W) -> (B, num_kp, 2) keypoints.

    `pos_x` / `pos_y` (buffers, in the state dict) are the pixel coordinates, linspace(-1, 1)
    over the width and the height; `temperature` is a buffer unless learnable.
    """

    def __init__(
        self,
        input_shape: Sequence[int],
        num_kp: int | None = 32,
        temperature: float = 1.0,
        learnable_temperature: bool = False,
    ) -> None:
        super().__init__()
        self._in_c, self._in_h, self._in_w = (int(d) for d in input_shape)
        self.nets: nn.Module | None = None
        self._num_kp = self._in_c
        if num_kp is not None:
            self.nets = nn.Conv2d(self._in_c, num_kp, kernel_size=1)
            self._num_kp = int(num_kp)
        value = torch.ones(1) * temperature
        if learnable_temperature:
            self.temperature = nn.Parameter(value)
        else:
            self.register_buffer("temperature", value)
        pos_x, pos_y = np.meshgrid(
            np.linspace(-1.0, 1.0, self._in_w), np.linspace(-1.0, 1.0, self._in_h)
        )
        self.register_buffer("pos_x", torch.from_numpy(pos_x.reshape(1, -1)).float())
        self.register_buffer("pos_y", torch.from_numpy(pos_y.reshape(1, -1)).float())

    def output_shape(self, input_shape: Sequence[int]) -> list[int]:
        return [self._num_kp, 2]

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        if self.nets is not None:
            feature = self.nets(feature)
        attention = F.softmax(
            feature.reshape(-1, self._in_h * self._in_w) / self.temperature, dim=-1
        )
        pos_x, pos_y = cast(torch.Tensor, self.pos_x), cast(torch.Tensor, self.pos_y)
        expected_x = torch.sum(pos_x * attention, dim=1, keepdim=True)
        expected_y = torch.sum(pos_y * attention, dim=1, keepdim=True)
        return torch.cat([expected_x, expected_y], 1).view(-1, self._num_kp, 2)


class SpatialMeanPool(nn.Module):
    """robomimic's `SpatialMeanPool`: the mean over every position, (B, C, ...) -> (B, C)."""

    def __init__(self, input_shape: Sequence[int]) -> None:
        super().__init__()
        self._in_c = int(input_shape[0])

    def output_shape(self, input_shape: Sequence[int]) -> list[int]:
        return [self._in_c]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(x, start_dim=2).mean(dim=2)


class VisualCore(nn.Module):
    """robomimic's `VisualCore`: backbone, optional pool, flatten, optional linear."""

    def __init__(
        self,
        input_shape: Sequence[int],
        *,
        pool: str | None = "SpatialSoftmax",
        pool_kwargs: dict | None = None,
        feature_dimension: int | None = 64,
    ) -> None:
        super().__init__()
        self.input_shape = tuple(int(d) for d in input_shape)
        self.backbone = ResNet18Conv(input_channel=self.input_shape[0])
        feat_shape = self.backbone.output_shape(self.input_shape)
        net_list: list[nn.Module] = [self.backbone]
        self.pool: nn.Module | None = None
        if pool == "SpatialSoftmax":
            self.pool = SpatialSoftmax(feat_shape, **(pool_kwargs or {}))
        elif pool == "SpatialMeanPool":
            self.pool = SpatialMeanPool(feat_shape)
        elif pool is not None:
            raise ValueError(
                f"pool {pool!r} is not supported; supported: SpatialSoftmax, SpatialMeanPool, None"
            )
        if self.pool is not None:
            feat_shape = cast(Any, self.pool).output_shape(feat_shape)
            net_list.append(self.pool)
        net_list.append(nn.Flatten(start_dim=1, end_dim=-1))
        self.output_dim = int(np.prod(feat_shape))
        if feature_dimension is not None:
            net_list.append(nn.Linear(self.output_dim, feature_dimension))
            self.output_dim = int(feature_dimension)
        self.nets = nn.Sequential(*net_list)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nets(x)


def center_crop(images: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """The centre crop of (..., C, H, W) images: rows from int((H - height) / 2), as robomimic."""
    top = int((images.shape[-2] - height) / 2)
    left = int((images.shape[-1] - width) / 2)
    return images[..., top : top + height, left : left + width]


class CropRandomizer(nn.Module):
    """robomimic's `CropRandomizer` (one crop, no position encoding).

    At evaluation the centre crop; in training a uniformly random crop of each image
    (robomimic's augmentation; it draws from torch's generator).
    """

    def __init__(self, crop_height: int, crop_width: int) -> None:
        super().__init__()
        self.crop_height = int(crop_height)
        self.crop_width = int(crop_width)

    def output_shape(self, input_shape: Sequence[int]) -> list[int]:
        return [int(input_shape[0]), self.crop_height, self.crop_width]

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return center_crop(images, self.crop_height, self.crop_width)
        batch, _, h, w = images.shape
        tops = torch.randint(0, h - self.crop_height + 1, (batch,), device=images.device)
        lefts = torch.randint(0, w - self.crop_width + 1, (batch,), device=images.device)
        rows = tops[:, None] + torch.arange(self.crop_height, device=images.device)
        cols = lefts[:, None] + torch.arange(self.crop_width, device=images.device)
        index = torch.arange(batch, device=images.device)[:, None, None]
        # (B, crop_h, crop_w, C) gathered per image, back to channels first.
        return images.permute(0, 2, 3, 1)[index, rows[:, :, None], cols[:, None, :]].permute(
            0, 3, 1, 2
        )


def replace_bn_with_gn(
    module: nn.Module, features_per_group: int = GN_FEATURES_PER_GROUP
) -> nn.Module:
    """Swap every BatchNorm2d under `module` for GroupNorm(C // features_per_group, C), in place."""
    for name, child in list(module.named_children()):
        if isinstance(child, nn.BatchNorm2d):
            groups = child.num_features // features_per_group
            setattr(module, name, nn.GroupNorm(groups, child.num_features))
        else:
            replace_bn_with_gn(child, features_per_group)
    return module


class PointNet(nn.Module):
    """DexCap's `PointNet`: (B, N, C) points -> (B, output_dim).

    1x1 Conv1d layers with ReLU (`layers.0`, `layers.2`, ...), a max pool over the points,
    then `fc_layers.0`, a Linear. DexCap builds it with C = 6 (xyz + rgb), layers 32, 64,
    128, 256 and 64 outputs. Where DexCap keeps a random 1000 of more points inside the
    forward pass (an unseeded `randperm`), dexdash's policies subsample before it, from a
    generator seeded per episode (`dexdash.policy.checkpoint.obs_spec.ObsSpec.vision_inputs`); the
    network is pointwise up to the max pool, so which order the points come in is immaterial.
    """

    def __init__(
        self,
        input_dim: int = 6,
        output_dim: int = 64,
        layer_dims: Sequence[int] = (32, 64, 128, 256),
    ) -> None:
        super().__init__()
        self.layers = nn.ModuleList()
        prev = int(input_dim)
        for dim in layer_dims:
            self.layers.append(nn.Conv1d(prev, int(dim), 1))
            self.layers.append(nn.ReLU())
            prev = int(dim)
        self.layers.append(nn.AdaptiveMaxPool1d(1))
        self.fc_layers = nn.Sequential(nn.Linear(prev, int(output_dim)), nn.Identity())
        self.output_dim = int(output_dim)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        x = points.permute(0, 2, 1).contiguous()
        for layer in self.layers:
            x = layer(x)
        return self.fc_layers(x.view(x.size(0), -1))
