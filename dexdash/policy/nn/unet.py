"""Chi et al.'s ConditionalUnet1D (Diffusion Policy), as robomimic ships it.

Module and parameter names match robomimic's, so a `policy.noise_pred_net.*` state dict from
a robomimic checkpoint loads into this network unchanged.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import cast

import torch
from torch import nn


class SinusoidalPosEmb(nn.Module):
    """Sinusoidal embedding (dim) of a batch of diffusion steps."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half_dim = self.dim // 2
        scale = math.log(10000) / (half_dim - 1)
        freq = torch.exp(torch.arange(half_dim, device=x.device) * -scale)
        emb = x[:, None].float() * freq[None, :]
        return torch.cat((emb.sin(), emb.cos()), dim=-1)


def step_encoder(dim: int) -> nn.Sequential:
    """The diffusion-step encoder: the sinusoidal embedding, then Linear, Mish, Linear."""
    return nn.Sequential(
        SinusoidalPosEmb(dim), nn.Linear(dim, dim * 4), nn.Mish(), nn.Linear(dim * 4, dim)
    )


class _Resample1d(nn.Module):
    """A stride-2 convolution over time that keeps the channels (its weights: `conv.*`)."""

    def __init__(self, conv: nn.Conv1d | nn.ConvTranspose1d) -> None:
        super().__init__()
        self.conv = conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class Downsample1d(_Resample1d):
    """Halves the time axis."""

    def __init__(self, dim: int) -> None:
        super().__init__(nn.Conv1d(dim, dim, 3, 2, 1))


class Upsample1d(_Resample1d):
    """Doubles the time axis."""

    def __init__(self, dim: int) -> None:
        super().__init__(nn.ConvTranspose1d(dim, dim, 4, 2, 1))


class Conv1dBlock(nn.Module):
    """Conv1d, GroupNorm, Mish."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int = 8):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, out_channels),
            nn.Mish(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    """Two conv blocks; FiLM (per-channel scale and bias from `cond`) between them."""

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        cond_dim: int,
        kernel_size: int = 3,
        n_groups: int = 8,
    ) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(
            [
                Conv1dBlock(in_channels, out_channels, kernel_size, n_groups=n_groups),
                Conv1dBlock(out_channels, out_channels, kernel_size, n_groups=n_groups),
            ]
        )
        self.out_channels = out_channels
        self.cond_encoder = nn.Sequential(
            nn.Mish(), nn.Linear(cond_dim, out_channels * 2), nn.Unflatten(-1, (-1, 1))
        )
        self.residual_conv = (
            nn.Conv1d(in_channels, out_channels, 1)
            if in_channels != out_channels
            else nn.Identity()
        )

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """x (B, C_in, T), cond (B, cond_dim) -> (B, C_out, T)."""
        out = self.blocks[0](x)
        embed = self.cond_encoder(cond).reshape(cond.shape[0], 2, self.out_channels, 1)
        out = embed[:, 0] * out + embed[:, 1]
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class ConditionalUnet1D(nn.Module):
    """Predicts the noise of an action chunk (B, T, input_dim) given step and global cond.

    The sequence length T must be divisible by `2 ** (len(down_dims) - 1)`.
    """

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        diffusion_step_embed_dim: int = 256,
        down_dims: Sequence[int] = (256, 512, 1024),
        kernel_size: int = 5,
        n_groups: int = 8,
    ) -> None:
        super().__init__()
        all_dims = [input_dim, *down_dims]
        start_dim = down_dims[0]
        dsed = diffusion_step_embed_dim
        self.diffusion_step_encoder = step_encoder(dsed)
        cond_dim = dsed + global_cond_dim
        in_out = list(itertools.pairwise(all_dims))
        mid_dim = all_dims[-1]

        def block(dim_in: int, dim_out: int) -> ConditionalResidualBlock1D:
            return ConditionalResidualBlock1D(
                dim_in, dim_out, cond_dim=cond_dim, kernel_size=kernel_size, n_groups=n_groups
            )

        self.mid_modules = nn.ModuleList([block(mid_dim, mid_dim), block(mid_dim, mid_dim)])
        self.down_modules = nn.ModuleList(
            nn.ModuleList(
                [
                    block(dim_in, dim_out),
                    block(dim_out, dim_out),
                    Downsample1d(dim_out) if i < len(in_out) - 1 else nn.Identity(),
                ]
            )
            for i, (dim_in, dim_out) in enumerate(in_out)
        )
        # robomimic upsamples after every up level (its is_last test never fires).
        self.up_modules = nn.ModuleList(
            nn.ModuleList([block(dim_out * 2, dim_in), block(dim_in, dim_in), Upsample1d(dim_in)])
            for dim_in, dim_out in reversed(in_out[1:])
        )
        self.final_conv = nn.Sequential(
            Conv1dBlock(start_dim, start_dim, kernel_size=kernel_size),
            nn.Conv1d(start_dim, input_dim, 1),
        )

    def forward(
        self,
        sample: torch.Tensor,
        timestep: torch.Tensor | int,
        global_cond: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """sample (B, T, input_dim), timestep () or (B,), global_cond (B, D) -> like sample."""
        x = sample.moveaxis(-1, -2)
        timesteps = timestep
        if not torch.is_tensor(timesteps):
            timesteps = torch.tensor([timesteps], dtype=torch.long, device=sample.device)
        elif timesteps.ndim == 0:
            timesteps = timesteps[None].to(sample.device)
        timesteps = timesteps.expand(sample.shape[0])
        feature = self.diffusion_step_encoder(timesteps)
        if global_cond is not None:
            feature = torch.cat([feature, global_cond], dim=-1)
        skips = []
        for level in self.down_modules:
            resnet, resnet2, downsample = cast(nn.ModuleList, level)
            x = resnet2(resnet(x, feature), feature)
            skips.append(x)
            x = downsample(x)
        for mid in self.mid_modules:
            x = mid(x, feature)
        for level in self.up_modules:
            resnet, resnet2, upsample = cast(nn.ModuleList, level)
            x = torch.cat((x, skips.pop()), dim=1)
            x = upsample(resnet2(resnet(x, feature), feature))
        return self.final_conv(x).moveaxis(-1, -2)
