"""LeRobot's ACT (Action Chunking Transformer) at inference, in plain torch.

The modules and their parameter names are LeRobot's (`model.encoder.layers.0.self_attn...`),
so a LeRobot `model.safetensors` loads as it is. At inference the VAE encoder is not run (the
latent is zeros, as LeRobot does outside training); its weights are loaded and kept. The
encoder's tokens are [latent, robot state, environment state, then each camera's feature map
pixels]: the cameras in the config's order, each through the one ResNet-18 backbone
(`dexdash.policy.lerobot.vision`), projected by a 1x1 conv and placed by a 2D sine
embedding.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.nn import functional

from dexdash.io.lerobot_features import ENV_STATE, IMAGE_PREFIX, STATE
from dexdash.policy.lerobot.vision import RESNET_CHANNELS, act_backbone, sinusoidal_2d

__all__ = ["ACT", "TemporalEnsembler"]

_ACTIVATIONS: dict[str, Callable[[Tensor], Tensor]] = {
    "relu": functional.relu,
    "gelu": functional.gelu,
    "glu": functional.glu,
}


def sinusoidal_table(n_positions: int, dim: int) -> Tensor:
    """(n_positions, dim) sine/cosine position embeddings ("Attention is all you need")."""
    exponents = 2 * (np.arange(dim) // 2) / dim
    table = np.arange(n_positions)[:, None] / np.power(10000, exponents)[None, :]
    table[:, 0::2] = np.sin(table[:, 0::2])
    table[:, 1::2] = np.cos(table[:, 1::2])
    return torch.from_numpy(table).float()


def _sublayer(x: Tensor, norm: nn.Module, pre_norm: bool, fn: Callable[[Tensor], Tensor]) -> Tensor:
    """A residual sublayer: `x + fn(norm(x))` (pre-norm) or `norm(x + fn(x))` (post-norm)."""
    return x + fn(norm(x)) if pre_norm else norm(x + fn(x))


class _FeedForward(nn.Module):
    """The layers' position-wise feed-forward part (LeRobot's `linear1` / `linear2`)."""

    def __init__(self, cfg: Mapping[str, Any]) -> None:
        super().__init__()
        self.linear1 = nn.Linear(cfg["dim_model"], cfg["dim_feedforward"])
        self.linear2 = nn.Linear(cfg["dim_feedforward"], cfg["dim_model"])
        self.activation = _ACTIVATIONS[cfg["feedforward_activation"]]
        self.pre_norm = bool(cfg["pre_norm"])

    def feed_forward(self, x: Tensor) -> Tensor:
        return self.linear2(self.activation(self.linear1(x)))


class _EncoderLayer(_FeedForward):
    def __init__(self, cfg: Mapping[str, Any]) -> None:
        super().__init__(cfg)
        self.self_attn = nn.MultiheadAttention(cfg["dim_model"], cfg["n_heads"])
        self.norm1 = nn.LayerNorm(cfg["dim_model"])
        self.norm2 = nn.LayerNorm(cfg["dim_model"])

    def forward(self, x: Tensor, pos_embed: Tensor) -> Tensor:
        def attend(h: Tensor) -> Tensor:
            return self.self_attn(h + pos_embed, h + pos_embed, value=h)[0]

        x = _sublayer(x, self.norm1, self.pre_norm, attend)
        return _sublayer(x, self.norm2, self.pre_norm, self.feed_forward)


class _Encoder(nn.Module):
    def __init__(self, cfg: Mapping[str, Any], n_layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList([_EncoderLayer(cfg) for _ in range(n_layers)])
        self.norm: nn.Module = nn.LayerNorm(cfg["dim_model"]) if cfg["pre_norm"] else nn.Identity()

    def forward(self, x: Tensor, pos_embed: Tensor) -> Tensor:
        for layer in self.layers:
            x = layer(x, pos_embed)
        return self.norm(x)


class _DecoderLayer(_FeedForward):
    def __init__(self, cfg: Mapping[str, Any]) -> None:
        super().__init__(cfg)
        dim = cfg["dim_model"]
        self.self_attn = nn.MultiheadAttention(dim, cfg["n_heads"])
        self.multihead_attn = nn.MultiheadAttention(dim, cfg["n_heads"])
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.norm3 = nn.LayerNorm(dim)

    def forward(self, x: Tensor, memory: Tensor, query_pos: Tensor, memory_pos: Tensor) -> Tensor:
        def attend(h: Tensor) -> Tensor:
            return self.self_attn(h + query_pos, h + query_pos, value=h)[0]

        def cross(h: Tensor) -> Tensor:
            return self.multihead_attn(h + query_pos, memory + memory_pos, value=memory)[0]

        x = _sublayer(x, self.norm1, self.pre_norm, attend)
        x = _sublayer(x, self.norm2, self.pre_norm, cross)
        return _sublayer(x, self.norm3, self.pre_norm, self.feed_forward)


class _Decoder(nn.Module):
    def __init__(self, cfg: Mapping[str, Any]) -> None:
        super().__init__()
        self.layers = nn.ModuleList([_DecoderLayer(cfg) for _ in range(cfg["n_decoder_layers"])])
        self.norm = nn.LayerNorm(cfg["dim_model"])

    def forward(self, x: Tensor, memory: Tensor, query_pos: Tensor, memory_pos: Tensor) -> Tensor:
        for layer in self.layers:
            x = layer(x, memory, query_pos, memory_pos)
        return self.norm(x)


class ACT(nn.Module):
    """The ACT network of a LeRobot config (`config.json`'s fields) for its input features
    (`inputs`: name -> shape)."""

    def __init__(
        self, cfg: Mapping[str, Any], *, inputs: Mapping[str, tuple[int, ...]], action_dim: int
    ) -> None:
        super().__init__()
        dim, latent_dim = cfg["dim_model"], cfg["latent_dim"]
        state_dim, env_dim = inputs[STATE][0], inputs.get(ENV_STATE, (0,))[0]
        self.chunk_size = int(cfg["chunk_size"])
        self.latent_dim = int(latent_dim)
        self.has_env = env_dim > 0
        self.cameras = [key for key in inputs if key.startswith(IMAGE_PREFIX)]
        if cfg["use_vae"]:  # trained with the VAE encoder: its weights are in the file
            self.vae_encoder = _Encoder(cfg, cfg["n_vae_encoder_layers"])
            self.vae_encoder_cls_embed = nn.Embedding(1, dim)
            self.vae_encoder_robot_state_input_proj = nn.Linear(state_dim, dim)
            self.vae_encoder_action_input_proj = nn.Linear(action_dim, dim)
            self.vae_encoder_latent_output_proj = nn.Linear(dim, latent_dim * 2)
            n_tokens = 2 + self.chunk_size  # cls, state, the chunk's actions
            self.register_buffer("vae_encoder_pos_enc", sinusoidal_table(n_tokens, dim)[None])
        if self.cameras:
            self.backbone = act_backbone()
            self.encoder_img_feat_input_proj = nn.Conv2d(RESNET_CHANNELS, dim, kernel_size=1)
        self.encoder = _Encoder(cfg, cfg["n_encoder_layers"])
        self.decoder = _Decoder(cfg)
        self.encoder_robot_state_input_proj = nn.Linear(state_dim, dim)
        if self.has_env:
            self.encoder_env_state_input_proj = nn.Linear(env_dim, dim)
        self.encoder_latent_input_proj = nn.Linear(latent_dim, dim)
        self.encoder_1d_feature_pos_embed = nn.Embedding(2 + self.has_env, dim)
        self.decoder_pos_embed = nn.Embedding(self.chunk_size, dim)
        self.action_head = nn.Linear(dim, action_dim)
        self.n_obs_steps = 1
        self.window = slice(0, int(cfg["n_action_steps"]))

    def predict(
        self, inputs: Mapping[str, Tensor], generators: Sequence[torch.Generator] | None = None
    ) -> Tensor:
        """(B, chunk_size, A) normalised actions for (B, 1, ...) inputs (nothing is sampled)."""
        return self({key: value[:, -1] for key, value in inputs.items()})

    def forward(self, inputs: Mapping[str, Tensor]) -> Tensor:
        """(B, chunk_size, action_dim) normalised actions for normalised (B, ...) inputs."""
        state = inputs[STATE]
        batch = state.shape[0]
        latent = torch.zeros((batch, self.latent_dim), dtype=torch.float32, device=state.device)
        tokens = [
            self.encoder_latent_input_proj(latent),
            self.encoder_robot_state_input_proj(state),
        ]
        if self.has_env:
            tokens.append(self.encoder_env_state_input_proj(inputs[ENV_STATE]))
        pos = list(self.encoder_1d_feature_pos_embed.weight.unsqueeze(1))  # (1, D) each
        for camera in self.cameras:
            features = self.backbone(inputs[camera])
            cam_pos = sinusoidal_2d(features, self.encoder_1d_feature_pos_embed.embedding_dim // 2)
            features = self.encoder_img_feat_input_proj(features)
            tokens += list(features.flatten(2).permute(2, 0, 1))  # (h w) tokens of (B, D)
            pos += list(cam_pos.flatten(2).permute(2, 0, 1))
        encoder_in = torch.stack(tokens, dim=0)  # (S, B, D)
        pos_embed = torch.stack(pos, dim=0)  # (S, 1, D)
        memory = self.encoder(encoder_in, pos_embed)
        queries = torch.zeros(
            (self.chunk_size, batch, memory.shape[-1]), dtype=pos_embed.dtype, device=state.device
        )
        out = self.decoder(queries, memory, self.decoder_pos_embed.weight.unsqueeze(1), pos_embed)
        return self.action_head(out.transpose(0, 1))


class TemporalEnsembler:
    """ACT's temporal ensembling of one batch row: every step's chunk is averaged into the
    running chunk with weights exp(-coeff * i), i counted from the oldest prediction, and
    the first action is taken (LeRobot's online form of Algorithm 2 of the ACT paper)."""

    def __init__(self, coeff: float, chunk_size: int) -> None:
        self.weights = torch.exp(-coeff * torch.arange(chunk_size))
        self.cumsum = torch.cumsum(self.weights, dim=0)
        self.chunk_size = chunk_size
        self.actions: Tensor | None = None  # (chunk_left, A)
        self.counts: Tensor | None = None  # (chunk_left, 1)

    def update(self, chunk: Tensor) -> Tensor:
        """Add a (chunk_size, A) prediction; the (A,) action of this step."""
        if self.actions is None or self.counts is None:
            self.actions = chunk.clone()
            self.counts = torch.ones((self.chunk_size, 1), dtype=torch.long)
        else:
            self.actions *= self.cumsum[self.counts - 1]
            self.actions += chunk[:-1] * self.weights[self.counts]
            self.actions /= self.cumsum[self.counts]
            self.counts = torch.clamp(self.counts + 1, max=self.chunk_size)
            self.actions = torch.cat([self.actions, chunk[-1:]], dim=0)
            self.counts = torch.cat([self.counts, torch.ones_like(self.counts[-1:])])
        action, self.actions, self.counts = self.actions[0], self.actions[1:], self.counts[1:]
        return action
