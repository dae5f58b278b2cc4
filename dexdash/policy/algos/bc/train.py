"""bc's gradient step: an MLP with its deterministic head regressed onto the actions (what
robomimic's `bc` template trains)."""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from dexdash.contract import ACTION_DIM
from dexdash.policy.algos.bc.config import bc_settings
from dexdash.policy.algos.bc.policy import build_nets
from dexdash.policy.checkpoint.obs_spec import ObsSpec
from dexdash.policy.nn.obs_encoder import vision_encoder
from dexdash.policy.train.lr_schedule import lr_schedule
from dexdash.policy.train.trainer import Trainer, cpu_state, descend, optimizer_settings

__all__ = ["bc_trainer"]


def bc_trainer(
    config: dict[str, Any], spec: ObsSpec, device: torch.device, *, total_steps: int
) -> Trainer:
    """The bc `Trainer` on the observations of `spec`, for `total_steps` steps."""
    settings = bc_settings(config)
    if settings.head != "deterministic" or settings.rnn is not None:
        raise ValueError(
            "dexdash trains bc with an MLP and its deterministic head (what robomimic's "
            "`bc` template trains); for a Gaussian or GMM head or BC-RNN train with "
            "robomimic, whose checkpoints dexdash evaluates"
        )
    lr, weight_decay = optimizer_settings(config)
    encoder = vision_encoder(spec)  # built first: its weights draw from torch's seed first
    nets = build_nets(config, obs_dim=spec.obs_dim, action_dim=ACTION_DIM, encoder=encoder)
    nets = nets.to(device).train()
    policy = nets["policy"]
    optimizer = torch.optim.Adam(nets.parameters(), lr=lr, weight_decay=weight_decay)
    schedule = lr_schedule(optimizer, config, total_steps=total_steps)

    def step(obs: torch.Tensor, vision: dict[str, torch.Tensor], actions: torch.Tensor) -> float:
        features = obs[:, 0]
        if encoder is not None:
            features = encoder(features, {k: v[:, 0] for k, v in vision.items()})
        return descend(optimizer, schedule, F.mse_loss(policy(features), actions[:, 0]))

    return Trainer(step, lambda: (cpu_state(nets), None), {}, schedule)
