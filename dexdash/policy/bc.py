"""robomimic's plain BC: an MLP from normalised low-dim obs to tanh-squashed actions.

Parameter names match robomimic's `ActorNetwork` (`policy.nets.mlp._model.*`,
`policy.nets.decoder.nets.action.*`), so its `bc` low-dim checkpoints load unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from dexdash.errors import CheckpointError
from dexdash.policy import config as cfg
from dexdash.policy.base import Observation, check_batch, check_seeds
from dexdash.policy.checkpoint import Checkpoint
from dexdash.policy.device import resolve_device
from dexdash.policy.lowdim import LowDimSpec, load_weights, lowdim_spec


class _LowDimEncoder(nn.Module):
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs


class _MLP(nn.Module):
    def __init__(self, input_dim: int, layer_dims: Sequence[int]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        dim = input_dim
        for width in layer_dims:
            layers += [nn.Linear(dim, width), nn.ReLU()]
            dim = width
        self._model = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self._model(x)


class _ActionDecoder(nn.Module):
    def __init__(self, input_dim: int, action_dim: int) -> None:
        super().__init__()
        self.nets = nn.ModuleDict({"action": nn.Linear(input_dim, action_dim)})

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nets["action"](x)


class BCActor(nn.Module):
    """Encoder (identity on low-dim features), MLP with ReLU, linear head, tanh."""

    def __init__(self, obs_dim: int, action_dim: int, layer_dims: Sequence[int]) -> None:
        super().__init__()
        if not layer_dims:
            raise ValueError("algo.actor_layer_dims is empty; give at least one hidden width")
        self.nets = nn.ModuleDict(
            {
                "encoder": _LowDimEncoder(),
                "mlp": _MLP(obs_dim, layer_dims),
                "decoder": _ActionDecoder(layer_dims[-1], action_dim),
            }
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (B, obs_dim), normalised -> actions (B, action_dim) in [-1, 1]."""
        return torch.tanh(self.nets["decoder"](self.nets["mlp"](self.nets["encoder"](obs))))


def build_nets(config: Mapping[str, Any], *, obs_dim: int, action_dim: int) -> nn.ModuleDict:
    """`nets` with robomimic's names: `policy.nets.{encoder,mlp,decoder}`."""
    return nn.ModuleDict(
        {"policy": BCActor(obs_dim, action_dim, cfg.bc_layer_dims(config))}
    ).float()


class BCPolicy:
    """A trained BC policy; stateless between steps, so `start_episode` only sets the batch size."""

    def __init__(
        self, nets: nn.ModuleDict, spec: LowDimSpec, *, device: str | torch.device | None = None
    ) -> None:
        self.device = resolve_device(device)
        self.nets = nets.to(self.device).eval()
        self.spec = spec
        self._n = 1

    @classmethod
    def from_checkpoint(
        cls, ckpt: Checkpoint, *, device: str | torch.device | None = None
    ) -> BCPolicy:
        spec = lowdim_spec(ckpt)
        try:
            nets = build_nets(ckpt.config, obs_dim=spec.obs_dim, action_dim=ckpt.action_dim)
        except ValueError as exc:
            raise CheckpointError(ckpt.path, str(exc)) from None
        state = ckpt.model.get("nets", ckpt.model)
        load_weights(ckpt, nets, state, "model")
        return cls(nets, spec, device=device)

    def start_episode(self, n: int = 1, *, seeds: Sequence[int] | None = None) -> None:
        check_seeds(n, seeds)
        self._n = n

    def __call__(self, obs: Observation) -> np.ndarray:
        return self.act_batch([obs])[0]

    @torch.no_grad()
    def act_batch(self, obs_list: Sequence[Observation]) -> np.ndarray:
        check_batch("BCPolicy", self._n, obs_list)
        features = np.stack([self.spec.features(obs) for obs in obs_list])
        actions = self.nets["policy"](torch.as_tensor(features, device=self.device))
        return self.spec.action_normalizer.unnormalize(actions.float().cpu().numpy())
