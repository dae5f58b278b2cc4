"""A diffusion policy's gradient step: the UNet learns to predict the noise added to an
action chunk (or the chunk itself), conditioned on the observation frames; EMA weights are
kept beside the trained ones when the config enables them."""

from __future__ import annotations

import copy
import warnings
from typing import Any, cast

import torch
import torch.nn.functional as F
from torch import nn

from dexdash.contract import ACTION_DIM
from dexdash.policy.algos.diffusion_policy.config import (
    config_unet_sizes,
    diffusion_settings,
    robomimic_builds,
)
from dexdash.policy.algos.diffusion_policy.policy import build_nets, make_noise_scheduler
from dexdash.policy.checkpoint.obs_spec import ObsSpec
from dexdash.policy.nn.obs_encoder import vision_encoder
from dexdash.policy.train.lr_schedule import lr_schedule
from dexdash.policy.train.trainer import Trainer, cpu_state, descend, optimizer_settings

__all__ = ["diffusion_trainer"]


def diffusion_trainer(
    config: dict[str, Any], spec: ObsSpec, device: torch.device, *, total_steps: int
) -> Trainer:
    """The diffusion policy `Trainer` on the observations of `spec`, for `total_steps` steps."""
    from diffusers.training_utils import EMAModel

    settings = diffusion_settings(config)
    sizes = config_unet_sizes(settings, obs_dim=spec.obs_dim, action_dim=ACTION_DIM)
    builds = robomimic_builds(sizes)
    if not builds:
        warnings.warn(
            f"algo.unet (diffusion_step_embed_dim {sizes.diffusion_step_embed_dim}, "
            f"down_dims {list(sizes.down_dims)}, kernel_size {sizes.kernel_size}, n_groups "
            f"{sizes.n_groups}) is not robomimic's UNet (256, [256, 512, 1024], 5, 8): robomimic "
            "builds its default UNet whatever algo.unet says, so it cannot load this "
            "checkpoint; dexdash evaluates it",
            stacklevel=4,  # the caller of `train`
        )
    lr, weight_decay = optimizer_settings(config)
    nets = build_nets(sizes, obs_dim=spec.obs_dim, encoder=vision_encoder(spec)).to(device).train()
    scheduler = make_noise_scheduler(settings)
    optimizer = torch.optim.AdamW(nets.parameters(), lr=lr, weight_decay=weight_decay)
    schedule = lr_schedule(optimizer, config, total_steps=total_steps)
    ema = None
    if settings.ema_enabled:
        ema = EMAModel(nets.parameters(), power=settings.ema_power, use_ema_warmup=True)
    policy = cast(nn.ModuleDict, nets["policy"])

    def step(obs: torch.Tensor, vision: dict[str, torch.Tensor], actions: torch.Tensor) -> float:
        obs_cond = policy["obs_encoder"](obs, vision).flatten(start_dim=1)
        noise = torch.randn(actions.shape, device=device)
        timesteps = torch.randint(
            0, settings.num_train_timesteps, (actions.shape[0],), device=device
        ).long()
        noisy = scheduler.add_noise(actions, noise, timesteps)
        # The network predicts the noise ("epsilon") or the clean action chunk ("sample").
        target = actions if settings.prediction_type == "sample" else noise
        loss = F.mse_loss(policy["noise_pred_net"](noisy, timesteps, global_cond=obs_cond), target)
        value = descend(optimizer, schedule, loss)
        if ema is not None:
            ema.step(nets.parameters())
        return value

    def serialize() -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor] | None]:
        ema_state = None
        if ema is not None:
            averaged = copy.deepcopy(nets)
            ema.copy_to(averaged.parameters())
            ema_state = cpu_state(averaged)
        return cpu_state(nets), ema_state

    metadata = {"unet": {"n_groups": sizes.n_groups}, "robomimic_builds": builds}
    return Trainer(step, serialize, metadata, schedule)
