"""LeRobot's diffusion policy at inference, in plain torch.

The UNet's modules and parameter names are LeRobot's `DiffusionConditionalUnet1d`
(`diffusion.unet.down_modules.0.0.conv1.block.0.weight`, ...), so a LeRobot
`model.safetensors` loads as it is; its conv blocks and step encoder are those of
robomimic's UNet (`dexdash.policy.nn.unet`), which are named alike. The condition is the
`n_obs_steps` last observations' [state, each camera's image features, environment state]
flattened (the images through one `RgbEncoder`, `rgb_encoder.*`, or one per camera,
`rgb_encoder.<i>.*`, with `use_separate_rgb_encoder_per_camera`); the sampler starts
from Gaussian noise and runs the scheduler's steps, drawing its noise from the row's
generator (or torch's global one), as LeRobot's `conditional_sample` does. The chunk's
actions from the current step on are queued.

LeRobot's schedulers are today's diffusers `DDPMScheduler` and `DDIMScheduler`; their steps
are those of `dexdash.policy.algos.diffusion_policy.sampler` (DDPM's "diffusers" rule), bit
for bit, without importing diffusers (about 2.5 s of CPU in every process that loads one).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any, cast

import torch
from torch import Tensor, nn

from dexdash.io.lerobot_features import ENV_STATE, IMAGE_PREFIX, STATE
from dexdash.policy.algos.diffusion_policy.sampler import DDIMSampler, DDPMSampler
from dexdash.policy.lerobot.vision import RgbEncoder
from dexdash.policy.nn.unet import Conv1dBlock, step_encoder

__all__ = ["Diffusion"]


class _ResidualBlock(nn.Module):
    """Two conv blocks with FiLM conditioning between them (scale and bias, or bias)."""

    def __init__(self, channels_in: int, channels_out: int, cfg: Mapping[str, Any], cond_dim: int):
        super().__init__()
        kernel, groups = cfg["kernel_size"], cfg["n_groups"]
        self.scale = bool(cfg["use_film_scale_modulation"])
        self.channels_out = channels_out
        self.conv1 = Conv1dBlock(channels_in, channels_out, kernel, groups)
        film = channels_out * 2 if self.scale else channels_out
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, film))
        self.conv2 = Conv1dBlock(channels_out, channels_out, kernel, groups)
        self.residual_conv: nn.Module = (
            nn.Conv1d(channels_in, channels_out, 1)
            if channels_in != channels_out
            else nn.Identity()
        )

    def forward(self, x: Tensor, cond: Tensor) -> Tensor:
        out = self.conv1(x)
        embed = self.cond_encoder(cond).unsqueeze(-1)
        if self.scale:
            out = embed[:, : self.channels_out] * out + embed[:, self.channels_out :]
        else:
            out = out + embed
        return self.conv2(out) + self.residual_conv(x)


class _Unet(nn.Module):
    def __init__(self, cfg: Mapping[str, Any], *, action_dim: int, global_cond_dim: int) -> None:
        super().__init__()
        step_dim = cfg["diffusion_step_embed_dim"]
        self.diffusion_step_encoder = step_encoder(step_dim)
        cond = step_dim + global_cond_dim
        dims = list(cfg["down_dims"])
        in_out = [(action_dim, dims[0]), *itertools.pairwise(dims)]
        self.down_modules = nn.ModuleList()
        for i, (dim_in, dim_out) in enumerate(in_out):
            last = i >= len(in_out) - 1
            self.down_modules.append(
                nn.ModuleList([
                    _ResidualBlock(dim_in, dim_out, cfg, cond),
                    _ResidualBlock(dim_out, dim_out, cfg, cond),
                    nn.Conv1d(dim_out, dim_out, 3, 2, 1) if not last else nn.Identity(),
                ])
            )  # fmt: skip
        self.mid_modules = nn.ModuleList(
            [_ResidualBlock(dims[-1], dims[-1], cfg, cond) for _ in range(2)]
        )
        self.up_modules = nn.ModuleList()
        for i, (dim_out, dim_in) in enumerate(reversed(in_out[1:])):
            last = i >= len(in_out) - 1  # as LeRobot counts it: every up block upsamples
            self.up_modules.append(
                nn.ModuleList([
                    _ResidualBlock(dim_in * 2, dim_out, cfg, cond),
                    _ResidualBlock(dim_out, dim_out, cfg, cond),
                    nn.ConvTranspose1d(dim_out, dim_out, 4, 2, 1) if not last else nn.Identity(),
                ])
            )  # fmt: skip
        self.final_conv = nn.Sequential(
            Conv1dBlock(dims[0], dims[0], cfg["kernel_size"], 8),
            nn.Conv1d(dims[0], action_dim, 1),
        )

    def forward(self, x: Tensor, timestep: Tensor, global_cond: Tensor) -> Tensor:
        x = x.transpose(1, 2)  # (B, A, T)
        feature = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)
        skips = []
        for down in cast(list[nn.ModuleList], self.down_modules):  # residual x2, downsample
            x = down[1](down[0](x, feature), feature)
            skips.append(x)
            x = down[2](x)
        for mid in self.mid_modules:
            x = mid(x, feature)
        for up in cast(list[nn.ModuleList], self.up_modules):  # residual x2, upsample
            x = torch.cat((x, skips.pop()), dim=1)
            x = up[2](up[1](up[0](x, feature), feature))
        return self.final_conv(x).transpose(1, 2)


def _scheduler(cfg: Mapping[str, Any]) -> DDPMSampler | DDIMSampler:
    """The sampler of the config's `noise_scheduler_type`, built as LeRobot builds its
    diffusers scheduler, its inference timesteps set."""
    kind = cfg["noise_scheduler_type"]
    common: dict[str, Any] = {
        "num_train_timesteps": cfg["num_train_timesteps"],
        "beta_start": cfg["beta_start"],
        "beta_end": cfg["beta_end"],
        "beta_schedule": cfg["beta_schedule"],
        "clip_sample": cfg["clip_sample"],
        "clip_sample_range": cfg["clip_sample_range"],
        "prediction_type": cfg["prediction_type"],
    }
    sampler: DDPMSampler | DDIMSampler
    if kind == "DDPM":
        sampler = DDPMSampler(rule="diffusers", **common)
    elif kind == "DDIM":
        sampler = DDIMSampler(**common)
    else:
        raise ValueError(f"noise_scheduler_type {kind!r} is not one of DDPM, DDIM")
    steps = cfg.get("num_inference_steps") or cfg["num_train_timesteps"]
    sampler.set_timesteps(int(steps))
    return sampler


class Diffusion(nn.Module):
    """The diffusion policy of a LeRobot config (`config.json`'s fields) for its input
    features (`inputs`: name -> shape); its weights are `diffusion.unet.*` and
    `diffusion.rgb_encoder.*`."""

    def __init__(
        self, cfg: Mapping[str, Any], *, inputs: Mapping[str, tuple[int, ...]], action_dim: int
    ) -> None:
        super().__init__()
        self.n_obs_steps = int(cfg["n_obs_steps"])
        self.horizon = int(cfg["horizon"])
        self.action_dim = action_dim
        self.cameras = [key for key in inputs if key.startswith(IMAGE_PREFIX)]
        self.has_env = ENV_STATE in inputs
        step_dim = inputs[STATE][0] + inputs.get(ENV_STATE, (0,))[0]
        self.separate_encoders = bool(cfg.get("use_separate_rgb_encoder_per_camera"))
        if self.cameras:
            shape = inputs[self.cameras[0]]
            self.rgb_encoder: nn.Module = (
                nn.ModuleList([RgbEncoder(cfg, shape) for _ in self.cameras])
                if self.separate_encoders
                else RgbEncoder(cfg, shape)
            )
            step_dim += 2 * int(cfg["spatial_softmax_num_keypoints"]) * len(self.cameras)
        self.unet = _Unet(cfg, action_dim=action_dim, global_cond_dim=step_dim * self.n_obs_steps)
        self.scheduler = _scheduler(cfg)
        start = self.n_obs_steps - 1
        self.window = slice(start, start + int(cfg["n_action_steps"]))

    def _image_features(self, inputs: Mapping[str, Tensor]) -> Tensor:
        """(B, S, n_cameras * F) features of the (B, S, 3, H, W) images of each camera."""
        images = torch.stack([inputs[key] for key in self.cameras], dim=2)  # (B, S, n, ...)
        batch, steps = images.shape[:2]
        if self.separate_encoders:
            encoders = cast(list[RgbEncoder], list(cast(nn.ModuleList, self.rgb_encoder)))
            per_camera = [
                encoder(images[:, :, i].flatten(0, 1)).reshape(batch, steps, -1)
                for i, encoder in enumerate(encoders)
            ]
            return torch.cat(per_camera, dim=-1)
        features = self.rgb_encoder(images.flatten(0, 2))
        return features.reshape(batch, steps, -1)

    def predict(
        self, inputs: Mapping[str, Tensor], generators: Sequence[torch.Generator] | None = None
    ) -> Tensor:
        """(B, horizon, A) normalised actions for (B, n_obs_steps, ...) inputs."""
        parts = [inputs[STATE]]
        if self.cameras:
            parts.append(self._image_features(inputs))
        if self.has_env:
            parts.append(inputs[ENV_STATE])
        cond = torch.cat(parts, dim=-1).flatten(start_dim=1)
        batch = cond.shape[0]
        shape = (self.horizon, self.action_dim)
        if generators is None:
            noise = torch.randn((batch, *shape), dtype=cond.dtype, device=cond.device)
            step_generator: Any = None
        else:
            noise = torch.cat([torch.randn((1, *shape), generator=g) for g in generators])
            noise = noise.to(cond.device)
            step_generator = generators[0] if len(generators) == 1 else list(generators)
        sample = noise
        for t in self.scheduler.timesteps:
            timestep = torch.full((batch,), t, dtype=torch.long, device=cond.device)
            output = self.unet(sample, timestep, cond)
            sample = self.scheduler.step(output, t, sample, generator=step_generator)
        return sample
