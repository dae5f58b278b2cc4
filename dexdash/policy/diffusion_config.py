"""The settings of a diffusion_policy config (horizons, scheduler, UNet sizes), checked.

Torch-free, so that a server checks a diffusion policy's config (and `dp_eval_steps`) from
the checkpoint's metadata without building its networks.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from dexdash.policy import config as cfg

__all__ = ["PREDICTION_TYPES", "SCHEDULERS", "DiffusionSettings", "diffusion_settings"]

SCHEDULERS = ("ddpm", "ddim")


@dataclass(frozen=True)
class DiffusionSettings:
    """Horizons, network sizes and the enabled scheduler of a diffusion_policy config."""

    observation_horizon: int
    action_horizon: int
    prediction_horizon: int
    scheduler: str
    num_train_timesteps: int
    num_inference_timesteps: int
    beta_schedule: str
    clip_sample: bool
    prediction_type: str
    set_alpha_to_one: bool
    steps_offset: int
    diffusion_step_embed_dim: int
    down_dims: tuple[int, ...]
    kernel_size: int
    n_groups: int
    ema_enabled: bool
    ema_power: float


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be an int >= 1; got {value!r}")
    return int(value)


PREDICTION_TYPES = ("epsilon", "sample")


def diffusion_settings(
    config: Mapping[str, Any], *, dp_eval_steps: int | None = None
) -> DiffusionSettings:
    """Read and check a diffusion_policy config; `dp_eval_steps` overrides the inference steps.

    Raises ValueError naming the offending setting.
    """
    ddpm_on = cfg.get(config, "algo.ddpm.enabled", None)
    ddim_on = cfg.get(config, "algo.ddim.enabled", None)
    if ddpm_on or (ddpm_on is None and not ddim_on):
        kind = "ddpm"
    elif ddim_on:
        kind = "ddim"
    else:
        raise ValueError("neither algo.ddpm.enabled nor algo.ddim.enabled is true; enable one")
    algo = cfg.merge(cfg.default_config(cfg.DIFFUSION_POLICY), config)["algo"]
    sched = algo[kind]
    horizon = algo["horizon"]
    to = _positive_int("algo.horizon.observation_horizon", horizon["observation_horizon"])
    ta = _positive_int("algo.horizon.action_horizon", horizon["action_horizon"])
    tp = _positive_int("algo.horizon.prediction_horizon", horizon["prediction_horizon"])
    if to - 1 + ta > tp:
        raise ValueError(
            f"observation_horizon - 1 + action_horizon = {to - 1 + ta} exceeds "
            f"prediction_horizon = {tp}; the executed actions must lie inside the chunk"
        )
    unet = algo["unet"]
    down_dims = tuple(int(d) for d in unet["down_dims"])
    if not down_dims:
        raise ValueError("algo.unet.down_dims is empty; give at least one level")
    factor = 2 ** (len(down_dims) - 1)
    if tp % factor:
        raise ValueError(
            f"prediction_horizon {tp} is not divisible by {factor} "
            f"(2 ** (len(down_dims) - 1) for down_dims {list(down_dims)})"
        )
    train_steps = _positive_int(f"algo.{kind}.num_train_timesteps", sched["num_train_timesteps"])
    steps = sched["num_inference_timesteps"] if dp_eval_steps is None else dp_eval_steps
    name = "dp_eval_steps" if dp_eval_steps is not None else f"algo.{kind}.num_inference_timesteps"
    steps = _positive_int(name, steps)
    if steps > train_steps:
        raise ValueError(
            f"{steps} inference steps exceed the {train_steps} training timesteps of {kind}; "
            f"allowed: 1..{train_steps}"
        )
    prediction_type = str(sched.get("prediction_type", "epsilon"))
    if prediction_type not in PREDICTION_TYPES:
        raise ValueError(
            f"algo.{kind}.prediction_type {prediction_type!r} is not supported; "
            f"allowed: {', '.join(PREDICTION_TYPES)}"
        )
    return DiffusionSettings(
        observation_horizon=to,
        action_horizon=ta,
        prediction_horizon=tp,
        scheduler=kind,
        num_train_timesteps=train_steps,
        num_inference_timesteps=steps,
        beta_schedule=str(sched.get("beta_schedule", "squaredcos_cap_v2")),
        clip_sample=bool(sched.get("clip_sample", True)),
        prediction_type=prediction_type,
        set_alpha_to_one=bool(sched.get("set_alpha_to_one", True)),
        steps_offset=int(sched.get("steps_offset", 0)),
        diffusion_step_embed_dim=int(unet["diffusion_step_embed_dim"]),
        down_dims=down_dims,
        kernel_size=int(unet["kernel_size"]),
        n_groups=int(unet["n_groups"]),
        ema_enabled=bool(algo["ema"].get("enabled", False)),
        ema_power=float(algo["ema"].get("power", 0.75)),
    )
