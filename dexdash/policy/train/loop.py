"""The training loop: an algorithm of `dexdash.policy.algos` (`bc`, `diffusion_policy`)
trained on a robomimic HDF5, written as robomimic checkpoints.

Samples follow robomimic's SequenceDataset with frame stacking (`dexdash.policy.train.data`).
Features are concatenated in the sorted order of their keys; low-dim ones are normalised
with their mean/std (robomimic's rules); actions are mapped onto [-1, 1] by robomimic 0.5's
min_max rule (the range the diffusion scheduler clips samples to, and bc's tanh covers).

Vision keys are trained through the encoders dexdash evaluates
(`dexdash.policy.nn.obs_encoder`): `<camera>_image` keys as robomimic's `rgb` obs
(VisualCore on ResNet18Conv, SpatialSoftmax, 64 features; random crops of 90 % of the image
as robomimic's CropRandomizer augments them; GroupNorm for a diffusion policy), `pointcloud`
as DexCap does (a `low_dim` key encoded by PointNet, a random 1000 of the cloud's points
each batch). The checkpoints are what robomimic's own `train.py` writes for the chosen
robomimic version (`dexdash.policy.checkpoint.robomimic_form`), so robomimic's
`policy_from_checkpoint` loads the low-dim and image ones (a point-cloud one loads in
DexCap's fork). The algorithm's own step is its `Trainer`
(`dexdash.policy.algos.<name>.train`).
"""

from __future__ import annotations

import contextlib
import math
import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from dexdash import __version__
from dexdash.contract import ACTION_DIM
from dexdash.errors import DexdashError, TrainingError
from dexdash.policy.algos import Algo, default_config
from dexdash.policy.algos import algo as algo_named
from dexdash.policy.checkpoint import config as cfg
from dexdash.policy.checkpoint import normalize
from dexdash.policy.checkpoint import robomimic_form as form
from dexdash.policy.checkpoint.file import Checkpoint, save_checkpoint
from dexdash.policy.checkpoint.normalize import ActionNormalizer
from dexdash.policy.checkpoint.obs_spec import ObsSpec, obs_spec
from dexdash.policy.device import resolve_device
from dexdash.policy.train.data import SequenceData, read_demos, sequence_index
from dexdash.policy.train.observations import observation_config, requested_keys, split_keys


@dataclass(frozen=True)
class TrainResult:
    """The final checkpoint, the mean training loss of each epoch and the periodic checkpoints."""

    path: Path
    final_loss: float
    losses: tuple[float, ...]
    epoch_paths: tuple[Path, ...] = ()


def _config(spec: Algo, overrides: dict | None) -> dict[str, Any]:
    config = cfg.merge(default_config(spec.name), overrides)
    config = spec.train_config(config, overrides)
    modalities = config["observation"]["modalities"]["obs"]
    others = {m: keys for m, keys in modalities.items() if m not in ("low_dim", "rgb") and keys}
    if others:
        raise ValueError(
            f"low_dim, rgb and point-cloud observations can be trained here; config asks for "
            f"{others}"
        )
    return config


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
    (`dexdash.policy.checkpoint.robomimic_form`).
    """
    algorithm = algo_named(algo)
    with _setting_errors():
        _check_args(epochs, batch_size, lr, checkpoint_every)
        form.check_version(robomimic_version, algo)
    dataset, out = Path(dataset), Path(out)
    with _setting_errors():
        config = _config(algorithm, config_overrides)
    env_args, keys, episodes = read_demos(dataset, requested_keys(obs_keys, config_overrides))
    inputs = split_keys(keys, episodes)
    observation_config(config, inputs, config_overrides)
    rgb_keys, low_keys = inputs.rgb, inputs.low_dim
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

    shapes = inputs.shapes
    dims = {k: int(np.prod(shapes[k])) for k in low_keys}
    raw_obs = {
        k: np.concatenate([e.obs[k].reshape(len(e), -1) for e in episodes]) for k in low_keys
    }
    vision_obs = {
        k: np.concatenate([e.obs[k] for e in episodes]).astype(
            np.uint8 if k in rgb_keys else np.float32
        )
        for k in (*rgb_keys, *inputs.clouds)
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

    with _setting_errors():
        to, tp = algorithm.sample_horizons(config)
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
        trainer = algorithm.make_trainer(config, spec, torch_device, total_steps=batches * epochs)
    marker = {
        "version": __version__,
        "robomimic_version": robomimic_version,
        "features": list(inputs.features),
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
                nets, version=robomimic_version, with_ema=algorithm.ema, ema=ema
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


def _training_spec(
    algo: str,
    config: dict[str, Any],
    shapes: dict[str, list[int]],
    obs_stats: dict[str, Any],
    action_stats: dict[str, Any] | None,
) -> ObsSpec:
    """The `ObsSpec` the trained checkpoint will have (what evaluation encodes with)."""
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
