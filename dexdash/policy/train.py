"""Train a `diffusion_policy` or `bc` on a robomimic HDF5 and write robomimic checkpoints.

Samples follow robomimic's SequenceDataset with frame stacking (`dexdash.policy.train_data`).
Features are concatenated in the sorted order of their keys; low-dim ones are normalised
with their mean/std (robomimic's rules); actions are mapped onto [-1, 1] by robomimic 0.5's
min_max rule (the range the diffusion scheduler clips samples to, and bc's tanh covers).

Vision keys are trained through the encoders dexdash evaluates (`dexdash.policy.obs_encoder`):
`<camera>_image` keys as robomimic's `rgb` obs (VisualCore on ResNet18Conv, SpatialSoftmax,
64 features; random crops of 90 % of the image as robomimic's CropRandomizer augments them;
GroupNorm for a diffusion policy), `pointcloud` as DexCap does (a `low_dim` key encoded by
PointNet, a random 1000 of the cloud's points each batch). The checkpoints are what
robomimic's own `train.py` writes for the chosen robomimic version
(`dexdash.policy.robomimic_form`), so robomimic's `policy_from_checkpoint` loads the low-dim
and image ones (a point-cloud one loads in DexCap's fork).
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from dexdash import __version__
from dexdash.contract import ACTION_DIM
from dexdash.errors import DexdashError, TrainingError, UnknownNameError
from dexdash.policy import config as cfg
from dexdash.policy import normalize
from dexdash.policy import robomimic_form as form
from dexdash.policy.checkpoint import save_checkpoint
from dexdash.policy.device import resolve_device
from dexdash.policy.lr_schedule import LRSchedule, lr_schedule
from dexdash.policy.normalize import ActionNormalizer
from dexdash.policy.obs_spec import ObsSpec
from dexdash.policy.train_data import SequenceData, read_demos, sequence_index


@dataclass(frozen=True)
class TrainResult:
    """The final checkpoint, the mean training loss of each epoch and the periodic checkpoints."""

    path: Path
    final_loss: float
    losses: tuple[float, ...]
    epoch_paths: tuple[Path, ...] = ()


def _config(algo: str, overrides: dict | None) -> dict[str, Any]:
    config = cfg.merge(cfg.default_config(algo), overrides)
    if algo == cfg.DIFFUSION_POLICY:
        ddim_on = cfg.get(overrides or {}, "algo.ddim.enabled", None)
        ddpm_given = cfg.get(overrides or {}, "algo.ddpm.enabled", None)
        if ddim_on and ddpm_given is None:
            config["algo"]["ddpm"]["enabled"] = False
    modalities = config["observation"]["modalities"]["obs"]
    others = {m: keys for m, keys in modalities.items() if m not in ("low_dim", "rgb") and keys}
    if others:
        raise ValueError(
            f"low_dim, rgb and point-cloud observations can be trained here; config asks for "
            f"{others}"
        )
    return config


RGB_CROP_FRACTION = 0.9  # robomimic's image templates crop 76 of 84 pixels


def _rgb_encoder(height: int, width: int) -> dict[str, Any]:
    """robomimic's image-template encoder: VisualCore(ResNet18Conv, SpatialSoftmax(32), 64)
    and a CropRandomizer of 90 % of the image."""
    return {
        "core_class": "VisualCore",
        "core_kwargs": {
            "feature_dimension": 64,
            "flatten": True,
            "backbone_class": "ResNet18Conv",
            "backbone_kwargs": {"pretrained": False, "input_coord_conv": False},
            "pool_class": "SpatialSoftmax",
            "pool_kwargs": {
                "num_kp": 32,
                "learnable_temperature": False,
                "temperature": 1.0,
                "noise_std": 0.0,
                "output_variance": False,
            },
        },
        "obs_randomizer_class": "CropRandomizer",
        "obs_randomizer_kwargs": {
            "crop_height": round(RGB_CROP_FRACTION * height),
            "crop_width": round(RGB_CROP_FRACTION * width),
            "num_crops": 1,
            "pos_enc": False,
        },
    }


def _is_image(key: str, frame_shape: tuple[int, ...]) -> bool:
    return key.endswith("_image") and len(frame_shape) == 3 and frame_shape[-1] == 3


def _is_cloud(key: str, frame_shape: tuple[int, ...]) -> bool:
    from dexdash.policy.obs_spec import POINTCLOUD_MARK

    return POINTCLOUD_MARK in key and len(frame_shape) == 2


def _epoch_path(out: Path, epoch: int) -> Path:
    return out.with_name(f"{out.stem}_epoch{epoch}{out.suffix}")


@contextlib.contextmanager
def _setting_errors() -> Iterator[None]:
    """A ValueError about the arguments or the config becomes a TrainingError (the command
    line prints it without a traceback)."""
    try:
        yield
    except DexdashError:
        raise
    except ValueError as exc:
        raise TrainingError(str(exc)) from None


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
    """A CPU copy of the state dict; a tensor registered under two names (robomimic's
    VisualCore names its backbone twice) stays one tensor, so it is saved once."""
    copies: dict[tuple[int, torch.Size], torch.Tensor] = {}
    state = {}
    for name, value in module.state_dict().items():
        key = (value.data_ptr(), value.shape)
        if key not in copies:
            copies[key] = value.detach().cpu().clone()
        state[name] = copies[key]
    return state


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
    robomimic_version: str = form.DEFAULT_VERSION,
    obs_keys: list[str] | None = None,
) -> TrainResult:
    """Train `algo` (`diffusion_policy` or `bc`) on `dataset`, write the checkpoint to `out`.

    `obs_keys` are the observations the policy reads (default: the config's, else every
    low-dim key dexdash records); `<camera>_image` and `pointcloud` keys are vision keys.

    `config_overrides` merges into the default robomimic config (e.g. smaller
    `algo.unet.down_dims`); `epochs`, `batch_size`, `lr` and `seed` always win over it. Every
    `checkpoint_every` epochs (0: never) a checkpoint `<out stem>_epoch<k><suffix>` is written.
    The checkpoints have the form robomimic `robomimic_version` writes and reads
    (`dexdash.policy.robomimic_form`).
    """
    if algo not in cfg.TRAINABLE_ALGOS:
        raise UnknownNameError("algorithm", algo, cfg.TRAINABLE_ALGOS)
    with _setting_errors():
        _check_args(epochs, batch_size, lr, checkpoint_every)
        form.check_version(robomimic_version, algo)
    dataset, out = Path(dataset), Path(out)
    with _setting_errors():
        config = _config(algo, config_overrides)
    requested = obs_keys
    if requested is None:
        given = cfg.get(config_overrides or {}, "observation.modalities.obs", None) or {}
        named = [k for m in ("low_dim", "rgb") for k in given.get(m) or ()]
        requested = named or None
    env_args, keys, episodes = read_demos(dataset, None if requested is None else list(requested))

    # robomimic concatenates features in the sorted order of the keys (`all_shapes`).
    features = sorted(keys)
    frame_shapes = {k: tuple(episodes[0].obs[k].shape[1:]) for k in features}
    rgb_keys = [k for k in features if _is_image(k, frame_shapes[k])]
    cloud_keys = [k for k in features if _is_cloud(k, frame_shapes[k])]
    low_keys = [k for k in features if k not in rgb_keys and k not in cloud_keys]
    modalities = config["observation"]["modalities"]["obs"]
    modalities["low_dim"] = [k for k in keys if k not in rgb_keys]  # DexCap: clouds are low_dim
    modalities["rgb"] = [k for k in keys if k in rgb_keys]
    if rgb_keys:
        heights = {frame_shapes[k][:2] for k in rgb_keys}
        if len(heights) > 1:
            raise TrainingError(f"images of several sizes {sorted(heights)}; record one size")
        ((height, width),) = heights
        config["observation"]["encoder"]["rgb"] = cfg.merge(
            _rgb_encoder(height, width),
            cfg.get(config_overrides or {}, "observation.encoder.rgb", None) or {},
        )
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
    config["train"]["cuda"] = torch_device.type == "cuda"

    # Shapes as robomimic records them: images channels first (its processed shape).
    shapes = {
        k: [frame_shapes[k][2], *frame_shapes[k][:2]] if k in rgb_keys else list(frame_shapes[k])
        for k in features
    }
    dims = {k: int(np.prod(shapes[k])) for k in low_keys}
    raw_obs = {
        k: np.concatenate([e.obs[k].reshape(len(e), -1) for e in episodes]) for k in low_keys
    }
    vision_obs = {
        k: np.concatenate([e.obs[k] for e in episodes]).astype(
            np.uint8 if k in rgb_keys else np.float32
        )
        for k in (*rgb_keys, *cloud_keys)
    }
    raw_actions = np.concatenate([e.actions for e in episodes]).astype(np.float64)
    obs_stats = {k: normalize.obs_stats(raw_obs[k], form=robomimic_version) for k in low_keys}
    obs_norm = normalize.obs_normalizer(
        low_keys, dims, obs_stats, float64_first=robomimic_version == "0.3"
    )
    action_stats = _action_stats(raw_actions, robomimic_version, algo)
    action_norm = (
        ActionNormalizer.identity(ACTION_DIM)
        if action_stats is None
        else ActionNormalizer.from_stats(action_stats[cfg.ACTION_KEY])
    )
    flat = (
        np.concatenate([raw_obs[k] for k in low_keys], axis=1)
        if low_keys
        else np.zeros((len(raw_actions), 0))
    )
    spec = _training_spec(algo, config, shapes, obs_stats, action_stats)

    if algo == cfg.DIFFUSION_POLICY:
        from dexdash.policy.diffusion import diffusion_settings

        with _setting_errors():
            settings = diffusion_settings(config)
        to, tp = settings.observation_horizon, settings.prediction_horizon
        config["train"].update(frame_stack=to, seq_length=tp)
    else:
        to = tp = 1
    obs_index, action_index = sequence_index(
        [len(e) for e in episodes], observation_horizon=to, prediction_horizon=tp
    )
    data = SequenceData(
        obs_norm.normalize(flat),
        action_norm.normalize(raw_actions),
        obs_index,
        action_index,
        vision=vision_obs,
    )
    batches = math.ceil(len(data) / batch_size)
    # robomimic's train.py records the schedule's length; DP's cosine schedule needs it.
    config["algo"]["optim_params"]["policy"].update(num_train_batches=batches, num_epochs=epochs)

    with _setting_errors():
        trainer = _trainer(algo, config, spec, torch_device, total_steps=batches * epochs)
    marker = {
        "version": __version__,
        "robomimic_version": robomimic_version,
        "features": features,
        **trainer.metadata,
    }
    written_config = form.version_config(config, version=robomimic_version, dataset=dataset)

    def write(path: Path, epoch: int, losses: list[float]) -> Path:
        nets, ema = trainer.serialize()
        return save_checkpoint(
            path,
            algo_name=algo,
            config=written_config,
            model=form.model_entry(
                nets, version=robomimic_version, diffusion=algo == cfg.DIFFUSION_POLICY, ema=ema
            ),
            env_metadata=form.env_metadata(env_args, version=robomimic_version),
            shape_metadata=form.shape_metadata(
                ACTION_DIM, shapes, version=robomimic_version, images=bool(rgb_keys)
            ),
            obs_normalization_stats=obs_stats,
            action_normalization_stats=action_stats,
            variable_state=form.variable_state(epoch) if robomimic_version == "0.5" else None,
            dexdash_metadata={**marker, "epoch_losses": list(losses)},
        )

    losses: list[float] = []
    epoch_paths: list[Path] = []
    bar = tqdm(range(1, epochs + 1), desc=f"train {algo}", unit="epoch", disable=not progress)
    for epoch in bar:
        order = rng.permutation(len(data))
        batch_losses = []
        for begin in range(0, len(order), batch_size):
            obs, vision, actions = data.batch(order[begin : begin + batch_size], rng=rng)
            batch_losses.append(
                trainer.step(
                    torch.as_tensor(obs, device=torch_device),
                    {k: torch.as_tensor(v, device=torch_device) for k, v in vision.items()},
                    torch.as_tensor(actions, device=torch_device),
                )
            )
        trainer.schedule.after_epoch()
        losses.append(float(np.mean(batch_losses)))
        bar.set_postfix(loss=f"{losses[-1]:.4g}")
        if checkpoint_every and epoch % checkpoint_every == 0:
            epoch_paths.append(write(_epoch_path(out, epoch), epoch, losses))
    bar.close()
    path = write(out, epochs, losses)
    return TrainResult(
        path=path, final_loss=losses[-1], losses=tuple(losses), epoch_paths=tuple(epoch_paths)
    )


def _action_stats(raw_actions: np.ndarray, version: str, algo: str) -> dict | None:
    """robomimic 0.5's min_max action stats; None for 0.3/0.4, which act with the network's
    output as it is (warning when that cannot reach the dataset's actions)."""
    if version == "0.5":
        return {cfg.ACTION_KEY: normalize.min_max_stats(raw_actions)}
    outside = np.flatnonzero(np.abs(raw_actions).max(axis=0) > 1.0)
    if outside.size:
        warnings.warn(
            f"robomimic {version} does not normalise actions, and a {algo} policy's output "
            f"lies in (-1, 1); {outside.size} of {raw_actions.shape[1]} action dims of this "
            f"dataset leave that range (dims {', '.join(map(str, outside[:8]))}"
            f"{', ...' if outside.size > 8 else ''}), so the policy cannot reproduce them. "
            "Write robomimic 0.5 (min_max action stats) unless the checkpoint must load in "
            "an older robomimic",
            stacklevel=3,
        )
    return None


@dataclass(frozen=True)
class _Trainer:
    """One gradient step (obs, actions) -> loss; the weights to save (nets, EMA or None);
    what the checkpoint records of the network under DEXDASH_KEY."""

    step: Callable[[torch.Tensor, dict[str, torch.Tensor], torch.Tensor], float]
    serialize: Callable[[], tuple[dict[str, torch.Tensor], dict[str, torch.Tensor] | None]]
    metadata: dict[str, Any]
    schedule: LRSchedule


def _optimizer_settings(config: dict[str, Any]) -> tuple[float, float]:
    optim = config["algo"]["optim_params"]["policy"]
    lr = float(optim["learning_rate"]["initial"])
    return lr, float(optim.get("regularization", {}).get("L2", 0.0))


def _training_spec(
    algo: str,
    config: dict[str, Any],
    shapes: dict[str, list[int]],
    obs_stats: dict[str, Any],
    action_stats: dict[str, Any] | None,
) -> ObsSpec:
    """The `ObsSpec` the trained checkpoint will have (what evaluation encodes with)."""
    from dexdash.policy.checkpoint import Checkpoint
    from dexdash.policy.obs_spec import obs_spec

    meta = form.shape_metadata(ACTION_DIM, shapes, version="0.5")
    draft = Checkpoint(
        path=Path("(training)"),
        algo_name=algo,
        config=config,
        model={},
        env_metadata={"env_name": "(training)"},
        shape_metadata=meta,
        obs_normalization_stats=obs_stats,
        action_normalization_stats=action_stats,
        raw={},
    )
    return obs_spec(draft)


def _encoder(spec: ObsSpec) -> nn.Module | None:
    if not spec.vision:
        return None
    from dexdash.policy.obs_encoder import ObservationGroupEncoder

    return ObservationGroupEncoder(spec)


def _bc_trainer(
    config: dict[str, Any], spec: ObsSpec, device: torch.device, *, total_steps: int
) -> _Trainer:
    from dexdash.policy.bc import build_nets
    from dexdash.policy.bc_config import bc_settings

    settings = bc_settings(config)
    if settings.head != "deterministic" or settings.rnn is not None:
        raise ValueError(
            "dexdash trains bc with an MLP and its deterministic head (what robomimic's "
            "`bc` template trains); for a Gaussian or GMM head or BC-RNN train with "
            "robomimic, whose checkpoints dexdash evaluates"
        )
    lr, weight_decay = _optimizer_settings(config)
    encoder = _encoder(spec)
    nets = build_nets(config, obs_dim=spec.obs_dim, action_dim=ACTION_DIM, encoder=encoder)
    nets = nets.to(device).train()
    policy = nets["policy"]
    optimizer = torch.optim.Adam(nets.parameters(), lr=lr, weight_decay=weight_decay)
    schedule = lr_schedule(optimizer, config, total_steps=total_steps)

    def step(obs: torch.Tensor, vision: dict[str, torch.Tensor], actions: torch.Tensor) -> float:
        features = obs[:, 0]
        if encoder is not None:
            features = encoder(features, {k: v[:, 0] for k, v in vision.items()})
        loss = F.mse_loss(policy(features), actions[:, 0])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.after_batch()
        return float(loss.detach())

    return _Trainer(step, lambda: (_cpu_state(nets), None), {}, schedule)


def _trainer(
    algo: str, config: dict[str, Any], spec: ObsSpec, device: torch.device, *, total_steps: int
) -> _Trainer:
    """The `_Trainer` of `algo` on the observations of `spec`, for `total_steps` steps."""
    if algo == cfg.BC:
        return _bc_trainer(config, spec, device, total_steps=total_steps)

    from diffusers.training_utils import EMAModel

    from dexdash.policy.diffusion import build_nets, diffusion_settings, make_noise_scheduler
    from dexdash.policy.diffusion_config import config_unet_sizes, robomimic_builds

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
            stacklevel=3,
        )
    lr, weight_decay = _optimizer_settings(config)
    nets = build_nets(sizes, obs_dim=spec.obs_dim, encoder=_encoder(spec)).to(device).train()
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
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        schedule.after_batch()
        if ema is not None:
            ema.step(nets.parameters())
        return float(loss.detach())

    def serialize() -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor] | None]:
        ema_state = None
        if ema is not None:
            averaged = copy.deepcopy(nets)
            ema.copy_to(averaged.parameters())
            ema_state = _cpu_state(averaged)
        return _cpu_state(nets), ema_state

    metadata = {"unet": {"n_groups": sizes.n_groups}, "robomimic_builds": builds}
    return _Trainer(step, serialize, metadata, schedule)
