"""Train a low-dim `diffusion_policy` or `bc` on a robomimic HDF5 and write robomimic checkpoints.

Samples follow robomimic's SequenceDataset with frame stacking: the sample at step `t` of a
demo holds observations `t-To+1 .. t` and actions `t-To+1 .. t-To+Tp`, the first frame
repeated before the demo's start and the last one after its end (`To = Tp = 1` for bc).
Observations are normalised with their mean/std; actions are mapped onto [-1, 1] with their
min/max (the range the diffusion scheduler clips samples to, and bc's tanh covers).
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import h5py
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from dexdash.errors import DatasetError, UnknownNameError
from dexdash.io.hdf5 import DatasetReader
from dexdash.policy import config as cfg
from dexdash.policy.checkpoint import save_checkpoint
from dexdash.policy.device import resolve_device
from dexdash.policy.lowdim import ACTION_STATS_KEY
from dexdash.policy.normalize import Normalizer, mean_std_stats, min_max_stats
from dexdash.sim.constants import ACTION_DIM, LOW_DIM_OBS_KEYS


@dataclass(frozen=True)
class TrainResult:
    """The final checkpoint, the mean training loss of each epoch and the periodic checkpoints."""

    path: Path
    final_loss: float
    losses: tuple[float, ...]
    epoch_paths: tuple[Path, ...] = ()


@dataclass(frozen=True, eq=False)
class SequenceData:
    """All demos' normalised obs (N, D) and actions (N, A), and per-sample index windows."""

    obs: np.ndarray
    actions: np.ndarray
    obs_index: np.ndarray
    action_index: np.ndarray

    def __len__(self) -> int:
        return int(self.obs_index.shape[0])

    def batch(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """obs (B, To, D) and actions (B, Tp, A) of samples `rows`."""
        return self.obs[self.obs_index[rows]], self.actions[self.action_index[rows]]


def sequence_index(
    lengths: list[int], *, observation_horizon: int, prediction_horizon: int
) -> tuple[np.ndarray, np.ndarray]:
    """Global row indices of every sample's obs window (Ns, To) and action window (Ns, Tp)."""
    obs_windows, action_windows = [], []
    start = 0
    for n in lengths:
        t = np.arange(n)[:, None]
        first = t - observation_horizon + 1
        obs_rows = np.clip(first + np.arange(observation_horizon), 0, n - 1)
        action_rows = np.clip(first + np.arange(prediction_horizon), 0, n - 1)
        obs_windows.append(obs_rows + start)
        action_windows.append(action_rows + start)
        start += n
    return np.concatenate(obs_windows), np.concatenate(action_windows)


def _file_obs_keys(path: Path, demo: str) -> list[str]:
    with h5py.File(path, "r") as f:
        group = f["data"][demo].get("obs")
        return sorted(group.keys()) if isinstance(group, h5py.Group) else []


def _obs_keys(path: Path, demo: str, requested: list[str] | None) -> list[str]:
    available = _file_obs_keys(path, demo)
    if requested is not None:
        missing = [k for k in requested if k not in available]
        if missing:
            raise DatasetError(
                f"{path} {demo}: no obs key(s) {', '.join(missing)}; "
                f"it has: {', '.join(available) or '(none)'}"
            )
        return list(requested)
    keys = [k for k in LOW_DIM_OBS_KEYS if k in available]
    if not keys:
        raise DatasetError(
            f"{path} {demo}: none of the low-dim obs keys {', '.join(LOW_DIM_OBS_KEYS)} "
            f"is recorded (it has: {', '.join(available) or 'no obs group'}); "
            "record the dataset with observations"
        )
    return keys


def _read(path: Path, requested: list[str] | None) -> tuple[dict, list[str], list[Any]]:
    with DatasetReader(path) as reader:
        if not reader.demo_names:
            raise DatasetError(f"{path}: holds no demos to train on")
        keys = _obs_keys(path, reader.demo_names[0], requested)
        episodes = [reader.episode(name, obs_keys=keys) for name in reader.demo_names]
        env_args = reader.env_args
    for name, episode in zip(reader.demo_names, episodes, strict=True):
        if episode.actions.shape[1] != ACTION_DIM:
            raise DatasetError(
                f"{path} {name}: actions have {episode.actions.shape[1]} dims; "
                f"dexdash policies act in {ACTION_DIM}"
            )
        if len(episode) == 0:
            raise DatasetError(f"{path} {name}: has no steps")
    return env_args, keys, episodes


def _config(algo: str, overrides: dict | None) -> dict[str, Any]:
    config = cfg.merge(cfg.default_config(algo), overrides)
    if algo == cfg.DIFFUSION_POLICY:
        ddim_on = cfg.get(overrides or {}, "algo.ddim.enabled", None)
        ddpm_given = cfg.get(overrides or {}, "algo.ddpm.enabled", None)
        if ddim_on and ddpm_given is None:
            config["algo"]["ddpm"]["enabled"] = False
    modalities = config["observation"]["modalities"]["obs"]
    others = {m: keys for m, keys in modalities.items() if m != "low_dim" and keys}
    if others:
        raise ValueError(f"only low_dim observations can be trained here; config asks for {others}")
    return config


def _epoch_path(out: Path, epoch: int) -> Path:
    return out.with_name(f"{out.stem}_epoch{epoch}{out.suffix}")


def _check_args(epochs: int, batch_size: int, lr: float, checkpoint_every: int) -> None:
    for name, value, low in (("epochs", epochs, 1), ("batch_size", batch_size, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an int >= {low}; got {value!r}")
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int):
        raise ValueError(f"checkpoint_every must be an int >= 0; got {checkpoint_every!r}")
    if checkpoint_every < 0:
        raise ValueError(f"checkpoint_every must be >= 0 (0: none); got {checkpoint_every}")
    if not (isinstance(lr, int | float) and math.isfinite(lr) and lr > 0):
        raise ValueError(f"lr must be a finite number > 0; got {lr!r}")


def _cpu_state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}


def train(
    *,
    dataset: Path,
    algo: str,
    out: Path,
    epochs: int,
    seed: int = 0,
    device: str | None = None,
    batch_size: int = 256,
    lr: float = 1e-4,
    checkpoint_every: int = 0,
    progress: bool = True,
    config_overrides: dict | None = None,
) -> TrainResult:
    """Train `algo` (`diffusion_policy` or `bc`) on `dataset`, write the checkpoint to `out`.

    `config_overrides` merges into the default robomimic config (e.g. smaller
    `algo.unet.down_dims`); `epochs`, `batch_size`, `lr` and `seed` always win over it. Every
    `checkpoint_every` epochs (0: never) a checkpoint `<out stem>_epoch<k><suffix>` is written.
    """
    if algo not in cfg.TRAINABLE_ALGOS:
        raise UnknownNameError("algorithm", algo, cfg.TRAINABLE_ALGOS)
    _check_args(epochs, batch_size, lr, checkpoint_every)
    dataset, out = Path(dataset), Path(out)
    config = _config(algo, config_overrides)
    requested = cfg.get(config_overrides or {}, "observation.modalities.obs.low_dim", None)
    env_args, keys, episodes = _read(dataset, None if requested is None else list(requested))

    config["observation"]["modalities"]["obs"]["low_dim"] = keys
    config["train"].update(
        data=os.fspath(dataset),
        output_dir=os.fspath(out.parent),
        num_epochs=epochs,
        batch_size=batch_size,
        seed=seed,
    )
    config["algo"]["optim_params"]["policy"]["learning_rate"]["initial"] = lr

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    torch_device = resolve_device(device)

    dims = {k: int(np.prod(episodes[0].obs[k].shape[1:])) for k in keys}
    raw_obs = {k: np.concatenate([e.obs[k].reshape(len(e), -1) for e in episodes]) for k in keys}
    raw_actions = np.concatenate([e.actions for e in episodes]).astype(np.float64)
    obs_stats = {k: mean_std_stats(raw_obs[k]) for k in keys}
    action_stats = {ACTION_STATS_KEY: min_max_stats(raw_actions)}
    obs_norm = Normalizer.concat([Normalizer.from_stats(obs_stats[k]) for k in keys])
    action_norm = Normalizer.from_stats(action_stats[ACTION_STATS_KEY])
    flat = np.concatenate([raw_obs[k] for k in keys], axis=1)

    if algo == cfg.DIFFUSION_POLICY:
        from dexdash.policy.diffusion import diffusion_settings

        settings = diffusion_settings(config)
        to, tp = settings.observation_horizon, settings.prediction_horizon
        config["train"].update(frame_stack=to, seq_length=tp)
    else:
        to = tp = 1
    obs_index, action_index = sequence_index(
        [len(e) for e in episodes], observation_horizon=to, prediction_horizon=tp
    )
    data = SequenceData(
        obs_norm.normalize(flat), action_norm.normalize(raw_actions), obs_index, action_index
    )

    obs_dim = sum(dims.values())
    shape_metadata = {
        "ac_dim": ACTION_DIM,
        "all_shapes": {k: list(episodes[0].obs[k].shape[1:]) for k in keys},
        "all_obs_keys": keys,
        "use_images": False,
    }
    step, serialize = _trainer(algo, config, obs_dim, torch_device)

    def write(path: Path, epoch: int, losses: list[float]) -> Path:
        return save_checkpoint(
            path,
            algo_name=algo,
            config=config,
            model=serialize(),
            env_metadata=env_args,
            shape_metadata=shape_metadata,
            obs_normalization_stats=obs_stats,
            action_normalization_stats=action_stats,
            variable_state={"epoch": epoch, "epoch_losses": list(losses)},
        )

    losses: list[float] = []
    epoch_paths: list[Path] = []
    bar = tqdm(range(1, epochs + 1), desc=f"train {algo}", unit="epoch", disable=not progress)
    for epoch in bar:
        order = rng.permutation(len(data))
        batch_losses = []
        for begin in range(0, len(order), batch_size):
            obs, actions = data.batch(order[begin : begin + batch_size])
            batch_losses.append(
                step(
                    torch.as_tensor(obs, device=torch_device),
                    torch.as_tensor(actions, device=torch_device),
                )
            )
        losses.append(float(np.mean(batch_losses)))
        bar.set_postfix(loss=f"{losses[-1]:.4g}")
        if checkpoint_every and epoch % checkpoint_every == 0:
            epoch_paths.append(write(_epoch_path(out, epoch), epoch, losses))
    bar.close()
    path = write(out, epochs, losses)
    return TrainResult(
        path=path, final_loss=losses[-1], losses=tuple(losses), epoch_paths=tuple(epoch_paths)
    )


def _trainer(algo: str, config: dict[str, Any], obs_dim: int, device: torch.device) -> tuple:
    """(step(obs, actions) -> loss, serialize() -> checkpoint `model`) for `algo`."""
    optim = config["algo"]["optim_params"]["policy"]
    lr = float(optim["learning_rate"]["initial"])
    weight_decay = float(optim.get("regularization", {}).get("L2", 0.0))
    if algo == cfg.BC:
        from dexdash.policy.bc import build_nets as build_bc

        nets = build_bc(config, obs_dim=obs_dim, action_dim=ACTION_DIM).to(device).train()
        optimizer = torch.optim.Adam(nets.parameters(), lr=lr, weight_decay=weight_decay)

        def bc_step(obs: torch.Tensor, actions: torch.Tensor) -> float:
            loss = F.mse_loss(nets["policy"](obs[:, 0]), actions[:, 0])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            return float(loss.detach())

        return bc_step, lambda: _cpu_state(nets)

    from diffusers.training_utils import EMAModel

    from dexdash.policy.diffusion import build_nets, diffusion_settings, make_noise_scheduler

    settings = diffusion_settings(config)
    nets = build_nets(settings, obs_dim=obs_dim, action_dim=ACTION_DIM).to(device).train()
    scheduler = make_noise_scheduler(settings)
    optimizer = torch.optim.AdamW(nets.parameters(), lr=lr, weight_decay=weight_decay)
    ema = None
    if settings.ema_enabled:
        ema = EMAModel(nets.parameters(), power=settings.ema_power, use_ema_warmup=True)
    policy = cast(nn.ModuleDict, nets["policy"])

    def diffusion_step(obs: torch.Tensor, actions: torch.Tensor) -> float:
        obs_cond = policy["obs_encoder"](obs).flatten(start_dim=1)
        noise = torch.randn(actions.shape, device=device)
        timesteps = torch.randint(
            0, settings.num_train_timesteps, (actions.shape[0],), device=device
        ).long()
        noisy = scheduler.add_noise(actions, noise, timesteps)
        # The network predicts the noise ("epsilon") or the clean action chunk ("sample").
        target = actions if settings.prediction_type == "sample" else noise
        loss = F.mse_loss(policy["noise_pred_net"](noisy, timesteps, global_cond=obs_cond), target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if ema is not None:
            ema.step(nets.parameters())
        return float(loss.detach())

    def serialize() -> dict[str, Any]:
        ema_state = None
        if ema is not None:
            averaged = copy.deepcopy(nets)
            ema.copy_to(averaged.parameters())
            ema_state = _cpu_state(averaged)
        return {"nets": _cpu_state(nets), "ema": ema_state}

    return diffusion_step, serialize
