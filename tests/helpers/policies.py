"""Tiny checkpoints and datasets for the policy tests (real torch, real HDF5, small nets)."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dexdash.contract import ACTION_DIM, DEXDASH_ENV_TYPE, LOW_DIM_OBS_KEYS
from dexdash.io.hdf5 import DatasetWriter, EpisodeData
from dexdash.policy.algos import BC, DIFFUSION_POLICY, default_config
from dexdash.policy.checkpoint import config as cfg
from dexdash.policy.checkpoint.file import save_checkpoint

OBS_DIMS = {
    "robot0_eef_pos": 6,
    "robot0_eef_quat": 8,
    "robot0_eef_hand": 32,
    "object_pos": 3,
    "object_quat": 4,
}
OBS_DIM = sum(OBS_DIMS.values())
ENV_ARGS = {"env_name": "lift_box", "type": DEXDASH_ENV_TYPE, "env_kwargs": {}}

SMALL_DP = {
    "algo": {
        "unet": {"down_dims": [16, 32], "diffusion_step_embed_dim": 16, "kernel_size": 3},
        "horizon": {"observation_horizon": 2, "action_horizon": 4, "prediction_horizon": 8},
        "ddpm": {"num_train_timesteps": 20, "num_inference_timesteps": 6},
        "ddim": {"num_train_timesteps": 20, "num_inference_timesteps": 4},
    }
}
SMALL_BC = {"algo": {"actor_layer_dims": [32, 32]}}


def make_obs(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {k: rng.normal(size=d) for k, d in OBS_DIMS.items()}


def dp_config(scheduler: str = "ddpm", ema: bool = True) -> dict[str, Any]:
    config = cfg.merge(default_config(DIFFUSION_POLICY), SMALL_DP)
    config["algo"]["ddpm"]["enabled"] = scheduler == "ddpm"
    config["algo"]["ddim"]["enabled"] = scheduler == "ddim"
    config["algo"]["ema"]["enabled"] = ema
    return config


def shape_metadata() -> dict[str, Any]:
    return {
        "ac_dim": ACTION_DIM,
        "all_shapes": {k: [d] for k, d in OBS_DIMS.items()},
        "all_obs_keys": list(OBS_DIMS),
        "use_images": False,
    }


def stats(seed: int = 0) -> tuple[dict, dict]:
    rng = np.random.default_rng(seed)
    obs = {
        k: {"mean": rng.normal(size=(1, d)).tolist(), "std": (rng.random((1, d)) + 0.5).tolist()}
        for k, d in OBS_DIMS.items()
    }
    obs["object_quat"]["std"] = [[0.0, 1.0, 1.0, 1.0]]  # a constant dimension
    actions = {
        "actions": {
            "offset": rng.normal(size=(1, ACTION_DIM)).tolist(),
            "scale": (rng.random((1, ACTION_DIM)) + 0.5).tolist(),
        }
    }
    return obs, actions


def dp_checkpoint_dict(scheduler: str = "ddpm", *, ema: bool = True, seed: int = 0) -> dict:
    """The keyword arguments of `save_checkpoint` for a random tiny diffusion policy."""
    from dexdash.policy.algos.diffusion_policy.config import config_unet_sizes
    from dexdash.policy.algos.diffusion_policy.policy import build_nets, diffusion_settings

    config = dp_config(scheduler, ema)
    torch.manual_seed(seed)
    sizes = config_unet_sizes(diffusion_settings(config), obs_dim=OBS_DIM, action_dim=ACTION_DIM)
    nets = build_nets(sizes, obs_dim=OBS_DIM)
    ema_state = None
    if ema:
        averaged = copy.deepcopy(nets)
        with torch.no_grad():
            for p in averaged.parameters():
                p.mul_(0.5)
        ema_state = averaged.state_dict()
    obs_stats, action_stats = stats(seed)
    return {
        "algo_name": DIFFUSION_POLICY,
        "config": config,
        "model": {"nets": nets.state_dict(), "ema": ema_state},
        "env_metadata": ENV_ARGS,
        "shape_metadata": shape_metadata(),
        "obs_normalization_stats": obs_stats,
        "action_normalization_stats": action_stats,
    }


def write_dp_checkpoint(path: Path, scheduler: str = "ddpm", **kwargs: Any) -> Path:
    return save_checkpoint(path, **dp_checkpoint_dict(scheduler, **kwargs))


def write_bc_checkpoint(path: Path, seed: int = 0, overrides: dict | None = None) -> Path:
    from dexdash.policy.algos.bc.policy import build_nets

    config = cfg.merge(cfg.merge(default_config(BC), SMALL_BC), overrides or {})
    torch.manual_seed(seed)
    nets = build_nets(config, obs_dim=OBS_DIM, action_dim=ACTION_DIM)
    obs_stats, action_stats = stats(seed)
    return save_checkpoint(
        path,
        algo_name=BC,
        config=config,
        model=nets.state_dict(),
        env_metadata=ENV_ARGS,
        shape_metadata=shape_metadata(),
        obs_normalization_stats=obs_stats,
        action_normalization_stats=action_stats,
    )


def demo_actions(obs: dict[str, np.ndarray], mixing: np.ndarray) -> np.ndarray:
    """A learnable obs -> action map: tanh of a fixed linear map of the eef position."""
    return np.tanh(obs["robot0_eef_pos"] @ mixing) + 0.5


def write_dataset(
    path: Path,
    *,
    demos: int = 4,
    steps: int = 24,
    seed: int = 0,
    with_obs: bool = True,
    action_dim: int = ACTION_DIM,
) -> Path:
    """A robomimic HDF5 whose actions follow `demo_actions` of smooth random obs."""
    rng = np.random.default_rng(seed)
    mixing = rng.normal(size=(6, action_dim))
    with DatasetWriter(path, env_args=ENV_ARGS) as writer:
        for i in range(demos):
            t = np.linspace(0, 1, steps)[:, None]
            obs = {
                k: np.sin(3 * t + rng.normal(size=(1, d))) + 0.1 * rng.normal(size=(steps, d))
                for k, d in OBS_DIMS.items()
            }
            obs["object_quat"][:, 0] = 1.0  # constant: zero std
            obs["agentview_image"] = rng.integers(0, 255, size=(steps, 4, 4, 3), dtype=np.uint8)
            actions = demo_actions(obs, mixing)
            writer.write_episode(
                i,
                EpisodeData(
                    actions=actions,
                    states=rng.normal(size=(steps, 5)),
                    rewards=np.zeros(steps),
                    dones=np.zeros(steps),
                    obs=obs if with_obs else {},
                ),
            )
    return path


assert tuple(OBS_DIMS) == LOW_DIM_OBS_KEYS


def claim_member_size(path: Path, suffix: str, claimed_bytes: int) -> Path:
    """Rewrite the zip archive at `path` so that its member ending in `suffix` claims to
    expand to `claimed_bytes` (in its local header and in the central directory) while its
    stored bytes stay as they are: a zip bomb's headers, without the bomb. Reading the
    member would fail its checks; refusing it from the headers reads nothing."""
    import struct
    import zipfile

    with zipfile.ZipFile(path) as archive:
        (member,) = [m for m in archive.infolist() if m.filename.endswith(suffix)]
        central = archive.start_dir  # type: ignore[attr-defined]
    data = bytearray(path.read_bytes())
    struct.pack_into("<I", data, member.header_offset + 22, claimed_bytes)  # local header
    offset = central
    while data[offset : offset + 4] == b"PK\x01\x02":
        name_len, extra_len, comment_len = struct.unpack_from("<HHH", data, offset + 28)
        (header_offset,) = struct.unpack_from("<I", data, offset + 42)
        if header_offset == member.header_offset:
            struct.pack_into("<I", data, offset + 24, claimed_bytes)
        offset += 46 + name_len + extra_len + comment_len
    path.write_bytes(bytes(data))
    return path
