"""The observation encoder of a policy, with robomimic's module names.

`ObservationGroupEncoder(spec)` is robomimic's encoder of the `obs` group: `nets.obs` is an
`ObservationEncoder` whose `obs_nets.<key>` are the vision keys' encoders (`VisualCore`,
`PointNet`) and `obs_randomizers.<key>` their crops (no parameters). Low-dim keys have no
network, so a low-dim policy's encoder has no parameters at all: its output is the
normalised low-dim features as they are.

Inputs: the low-dim features (..., D_low) float32 (normalised, concatenated in feature
order) and a dict of vision tensors (..., H, W, 3) uint8 images and (..., n, C) float32
clouds; any leading dims (batch, or batch and time for a diffusion policy). Images are
scaled to [0, 1] and moved channels first (robomimic's `process_obs`), centre-cropped at
evaluation, encoded, and each vision feature passes a ReLU (robomimic's and DexCap's
`feature_activation`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import cast

import torch
from torch import nn

from dexdash.policy.checkpoint.obs_spec import ObsSpec, PointCloudSettings, RgbSettings, VisionKey
from dexdash.policy.nn.encoders import CropRandomizer, PointNet, VisualCore, replace_bn_with_gn

__all__ = ["ObservationEncoder", "ObservationGroupEncoder", "process_images"]


def process_images(images: torch.Tensor) -> torch.Tensor:
    """uint8 (..., H, W, C) -> float32 (..., C, H, W) in [0, 1], as robomimic processes rgb."""
    x = (images.to(torch.float32) / 255.0).clamp(0.0, 1.0)
    return x.movedim(-1, -3)


def _vision_net(v: VisionKey) -> tuple[nn.Module, list[nn.Module | None]]:
    if isinstance(v.settings, PointCloudSettings):
        s = v.settings
        return PointNet(s.input_dim, s.output_dim, s.layer_dims), [None]
    assert isinstance(v.settings, RgbSettings)
    rgb = v.settings
    randomizers: list[nn.Module | None] = [None]
    input_shape = v.shape
    if rgb.crop is not None:
        crop = CropRandomizer(*rgb.crop)
        randomizers = [crop]
        input_shape = tuple(crop.output_shape(v.shape))
    pool_kwargs = None
    if rgb.pool == "SpatialSoftmax":
        pool_kwargs = {
            "num_kp": rgb.num_kp,
            "temperature": rgb.temperature,
            "learnable_temperature": rgb.learnable_temperature,
        }
    core = VisualCore(
        input_shape,
        pool=rgb.pool,
        pool_kwargs=pool_kwargs,
        feature_dimension=rgb.feature_dimension,
    )
    if rgb.group_norm:
        replace_bn_with_gn(core)
    return core, randomizers


class ObservationEncoder(nn.Module):
    """robomimic's `ObservationEncoder` for the keys of `spec`, in its feature order."""

    def __init__(self, spec: ObsSpec) -> None:
        super().__init__()
        self.spec = spec
        self.obs_nets = nn.ModuleDict()
        self.obs_randomizers = nn.ModuleDict()
        for v in spec.vision:
            net, randomizers = _vision_net(v)
            self.obs_nets[v.key] = net
            self.obs_randomizers[v.key] = nn.ModuleList(cast(list[nn.Module], randomizers))
        self.activation = nn.ReLU()
        offsets, start = {}, 0
        for key in spec.obs_keys:
            offsets[key] = (start, start + spec.obs_dims[key])
            start += spec.obs_dims[key]
        self._lowdim_slices = offsets
        self._kinds = {v.key: v.kind for v in spec.vision}

    def _encode(self, key: str, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-3] if self._kinds[key] == "rgb" else x.shape[:-2]
        if self._kinds[key] == "rgb":
            x = process_images(x.reshape(-1, *x.shape[-3:]))
        else:
            x = x.reshape(-1, *x.shape[-2:]).to(torch.float32)
        for rand in cast(nn.ModuleList, self.obs_randomizers[key]):
            if rand is not None:
                x = rand(x)
        x = self.activation(self.obs_nets[key](x))
        return x.reshape(*lead, -1)

    def forward(self, lowdim: torch.Tensor, vision: Mapping[str, torch.Tensor]) -> torch.Tensor:
        if not self._kinds:
            return lowdim
        parts = []
        for key in self.spec.order:
            if key in self._kinds:
                parts.append(self._encode(key, vision[key]))
            else:
                lo, hi = self._lowdim_slices[key]
                parts.append(lowdim[..., lo:hi])
        return torch.cat(parts, dim=-1)


class ObservationGroupEncoder(nn.Module):
    """robomimic's `ObservationGroupEncoder` of the `obs` group (`nets.obs`)."""

    def __init__(self, spec: ObsSpec) -> None:
        super().__init__()
        self.nets = nn.ModuleDict({"obs": ObservationEncoder(spec)})

    @property
    def has_vision(self) -> bool:
        return bool(cast(ObservationEncoder, self.nets["obs"]).spec.vision)

    def forward(self, lowdim: torch.Tensor, vision: Mapping[str, torch.Tensor]) -> torch.Tensor:
        return self.nets["obs"](lowdim, vision)


def vision_encoder(spec: ObsSpec) -> ObservationGroupEncoder | None:
    """The encoder of `spec`'s vision keys; None for a low-dim policy (robomimic's low-dim
    encoder has no parameters)."""
    return ObservationGroupEncoder(spec) if spec.vision else None
