"""The settings of a diffusion_policy config (horizons, scheduler, EMA) and the sizes of
its UNet, checked.

Torch-free, so that a server checks a diffusion policy's config (and `dp_eval_steps`) and
the shapes of its weights from the checkpoint's metadata without building its networks.
robomimic builds its UNet with ConditionalUnet1D's default sizes whatever `algo.unet` says,
so the sizes of a checkpoint's network come from its weights (`unet_sizes_of`), not from
its config; dexdash's training honours `algo.unet` (`config_unet_sizes`) and records in the
checkpoint whether robomimic could build that network (`robomimic_builds`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from dexdash.errors import CheckpointError
from dexdash.policy.checkpoint import config as cfg

if TYPE_CHECKING:
    from dexdash.policy.checkpoint.file import Checkpoint

NAME = "diffusion_policy"
ROBOMIMIC_N_GROUPS = 8

__all__ = [
    "DEXCAP_WINDOW",
    "FLAVORS",
    "NAME",
    "PREDICTION_TYPES",
    "ROBOMIMIC_N_GROUPS",
    "ROBOMIMIC_UNET",
    "SCHEDULERS",
    "CheckedNetwork",
    "DiffusionSettings",
    "UnetSizes",
    "algo_config",
    "check_checkpoint",
    "check_unet",
    "checked_network",
    "config_unet_sizes",
    "diffusion_settings",
    "inference_weights",
    "robomimic_builds",
    "sample_horizons",
    "train_config",
    "unet_sizes_of",
    "written_n_groups",
]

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
    # The chunk indices executed after an inference, [start, stop): robomimic's
    # [To - 1, To - 1 + Ta]; DexCap's fork queues window[3:13] of that window.
    execute_start: int = -1
    execute_stop: int = -1
    flavor: str = "robomimic"

    def __post_init__(self) -> None:
        if self.execute_start < 0:
            start = self.observation_horizon - 1
            object.__setattr__(self, "execute_start", start)
            object.__setattr__(self, "execute_stop", start + self.action_horizon)

    @property
    def executed_actions(self) -> int:
        """Actions executed per inference (what a batch aligns its rows on)."""
        return self.execute_stop - self.execute_start


FLAVORS = ("robomimic", "dexcap")
# DexCap's DiffusionPolicyUNetDex: `action_queue.extend(window[3:13])` of the Ta window.
DEXCAP_WINDOW = (3, 13)


def _positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be an int >= 1; got {value!r}")
    return int(value)


PREDICTION_TYPES = ("epsilon", "sample")


def diffusion_settings(
    config: Mapping[str, Any], *, dp_eval_steps: int | None = None, flavor: str = "robomimic"
) -> DiffusionSettings:
    """Read and check a diffusion_policy config; `dp_eval_steps` overrides the inference steps.
    `flavor` is whose code trained it: "robomimic", or "dexcap" (DexCap's fork, which
    executes `window[3:13]` of each inference's Ta-step window).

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
    algo = cfg.merge({"algo": algo_config()}, config)["algo"]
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
    # algo.unet is what dexdash trains (robomimic ignores it: `config_unet_sizes`).
    unet = algo["unet"]
    down_dims = tuple(int(d) for d in unet["down_dims"])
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
    start, stop = to - 1, to - 1 + ta
    if flavor == "dexcap":
        start, stop = to - 1 + DEXCAP_WINDOW[0], to - 1 + min(ta, DEXCAP_WINDOW[1])
        if stop <= start:
            raise ValueError(
                f"action_horizon {ta}: DexCap's policy executes actions 3..12 of each "
                "inference's window, so it needs an action_horizon of at least 4"
            )
    elif flavor not in FLAVORS:
        raise ValueError(f"flavor {flavor!r} is not one of {', '.join(FLAVORS)}")
    return DiffusionSettings(
        execute_start=start,
        execute_stop=stop,
        flavor=flavor,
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


@dataclass(frozen=True)
class UnetSizes:
    """The sizes of a ConditionalUnet1D: the config's, or read from trained weights."""

    input_dim: int
    global_cond_dim: int
    diffusion_step_embed_dim: int
    down_dims: tuple[int, ...]
    kernel_size: int
    n_groups: int = ROBOMIMIC_N_GROUPS


# robomimic builds its UNet with ConditionalUnet1D's default sizes whatever `algo.unet` says
# (`algo/diffusion_policy.py`); its GroupNorms have 8 groups, which no weight records.
ROBOMIMIC_UNET = {"diffusion_step_embed_dim": 256, "down_dims": (256, 512, 1024), "kernel_size": 5}
_NET = "policy.noise_pred_net."


def unet_sizes_of(state: Mapping[str, Any], *, n_groups: int = ROBOMIMIC_N_GROUPS) -> UnetSizes:
    """A UNet's sizes from its state dict (`policy.noise_pred_net.*` weights)."""
    try:
        dsed = int(state[f"{_NET}diffusion_step_encoder.1.weight"].shape[1])
        down: list[int] = []
        while f"{_NET}down_modules.{len(down)}.0.blocks.0.block.0.weight" in state:
            down.append(
                int(state[f"{_NET}down_modules.{len(down)}.0.blocks.0.block.0.weight"].shape[0])
            )
        first = state[f"{_NET}down_modules.0.0.blocks.0.block.0.weight"]
        cond = int(state[f"{_NET}down_modules.0.0.cond_encoder.1.weight"].shape[1])
    except (KeyError, IndexError, AttributeError) as exc:
        raise ValueError(f"the weights are not a ConditionalUnet1D's (no {exc})") from None
    return UnetSizes(
        input_dim=int(first.shape[1]),
        global_cond_dim=cond - dsed,
        diffusion_step_embed_dim=dsed,
        down_dims=tuple(down),
        kernel_size=int(first.shape[2]),
        n_groups=n_groups,
    )


def config_unet_sizes(settings: DiffusionSettings, *, obs_dim: int, action_dim: int) -> UnetSizes:
    """The UNet sizes a config's `algo.unet` describes (dexdash's training honours them);
    ValueError when they cannot be built for its horizons."""
    if not settings.down_dims:
        raise ValueError("algo.unet.down_dims is empty; give at least one level")
    sizes = UnetSizes(
        input_dim=action_dim,
        global_cond_dim=obs_dim * settings.observation_horizon,
        diffusion_step_embed_dim=settings.diffusion_step_embed_dim,
        down_dims=settings.down_dims,
        kernel_size=settings.kernel_size,
        n_groups=settings.n_groups,
    )
    check_unet(sizes, settings, obs_dim=obs_dim, action_dim=action_dim)
    return sizes


def robomimic_builds(sizes: UnetSizes) -> bool:
    """Whether robomimic, which ignores `algo.unet`, would build a UNet of these sizes."""
    return (
        sizes.diffusion_step_embed_dim == ROBOMIMIC_UNET["diffusion_step_embed_dim"]
        and sizes.down_dims == ROBOMIMIC_UNET["down_dims"]
        and sizes.kernel_size == ROBOMIMIC_UNET["kernel_size"]
        and sizes.n_groups == ROBOMIMIC_N_GROUPS
    )


def written_n_groups(ckpt: Checkpoint) -> int:
    """The GroupNorm groups of a checkpoint's UNet: what dexdash recorded when it trained it,
    else robomimic's 8 (no weight records them)."""
    unet = ckpt.dexdash_metadata.get("unet") or {}
    return int(unet.get("n_groups", ROBOMIMIC_N_GROUPS))


def inference_weights(
    ckpt: Checkpoint, settings: DiffusionSettings
) -> tuple[Mapping[str, Any], str]:
    """The weights robomimic acts with, and their name: `model["ema"]` when `algo.ema` is
    enabled, else `model["nets"]`. An enabled EMA without EMA weights is refused: robomimic
    would act with an untrained copy of the network. DexCap's fork denoises with the EMA
    UNet but encodes observations with the trained (`nets`) encoder."""
    model = ckpt.model
    if "nets" not in model:
        raise CheckpointError(
            ckpt.path, f"model has keys {', '.join(model) or '(none)'}; expected 'nets'"
        )
    if settings.ema_enabled:
        ema = model.get("ema")
        if not isinstance(ema, Mapping):
            raise CheckpointError(
                ckpt.path,
                "algo.ema.enabled is true but model['ema'] holds no weights; robomimic would "
                "act with an untrained EMA copy of the network",
            )
        if settings.flavor == "dexcap":
            merged = {k: v for k, v in ema.items() if k.startswith(_NET)}
            merged.update((k, v) for k, v in model["nets"].items() if not k.startswith(_NET))
            return merged, "model['ema'] (UNet) and model['nets'] (obs encoder)"
        return ema, "model['ema']"
    return model["nets"], "model['nets']"


def check_unet(
    sizes: UnetSizes, settings: DiffusionSettings, *, obs_dim: int, action_dim: int
) -> None:
    """ValueError unless the UNet fits the observations, actions and horizons."""
    if sizes.input_dim != action_dim:
        raise ValueError(f"the UNet predicts {sizes.input_dim}-dim actions, not {action_dim}")
    want = obs_dim * settings.observation_horizon
    if sizes.global_cond_dim != want:
        raise ValueError(
            f"the UNet is conditioned on {sizes.global_cond_dim} values; the observations give "
            f"{obs_dim} x observation_horizon {settings.observation_horizon} = {want}"
        )
    factor = 2 ** (len(sizes.down_dims) - 1)
    if settings.prediction_horizon % factor:
        raise ValueError(
            f"prediction_horizon {settings.prediction_horizon} is not divisible by {factor} "
            f"(2 ** (levels - 1) for down_dims {list(sizes.down_dims)})"
        )


@dataclass(frozen=True, eq=False)
class CheckedNetwork:
    """A diffusion checkpoint's settings and the weights it acts with, checked to fit."""

    settings: DiffusionSettings
    weights: Mapping[str, Any]
    weights_name: str
    sizes: UnetSizes


def checked_network(
    ckpt: Checkpoint, *, obs_dim: int, dp_eval_steps: int | None = None
) -> CheckedNetwork:
    """The settings, inference weights and UNet sizes of a diffusion checkpoint, checked
    against each other (tensor shapes only, so torch-free); CheckpointError naming the fault."""
    try:
        settings = diffusion_settings(ckpt.config, dp_eval_steps=dp_eval_steps, flavor=ckpt.flavor)
    except ValueError as exc:
        raise CheckpointError(ckpt.path, str(exc)) from None
    weights, what = inference_weights(ckpt, settings)
    try:
        sizes = unet_sizes_of(weights, n_groups=written_n_groups(ckpt))
        check_unet(sizes, settings, obs_dim=obs_dim, action_dim=ckpt.action_dim)
    except ValueError as exc:
        raise CheckpointError(ckpt.path, f"{what}: {exc}") from None
    return CheckedNetwork(settings, weights, what, sizes)


def check_eval_steps(config: Mapping[str, Any], dp_eval_steps: int) -> None:
    """ValueError unless `config` denoises in `dp_eval_steps` inference steps (1 up to its
    training timesteps)."""
    diffusion_settings(config, dp_eval_steps=dp_eval_steps)


def check_checkpoint(ckpt: Checkpoint, obs_dim: int, dp_eval_steps: int | None) -> None:
    """CheckpointError unless the checkpoint's settings and weights fit (`checked_network`)."""
    checked_network(ckpt, obs_dim=obs_dim, dp_eval_steps=dp_eval_steps)


def algo_config() -> dict[str, Any]:
    """robomimic's default `algo` block of diffusion_policy, with dexdash's defaults."""
    schedule = {"beta_schedule": "squaredcos_cap_v2", "clip_sample": True}
    return {
        # A constant rate (multistep without milestones); robomimic's template decays it on
        # a cosine ("scheduler_type": "cosine", 500 warmup steps).
        "optim_params": cfg.optim_params(
            "adamw",
            {
                "step_every_batch": True,
                "scheduler_type": "multistep",
                "num_cycles": 0.5,
                "warmup_steps": 0,
                "epoch_schedule": [],
            },
            l2=1e-6,
        ),
        "horizon": {"observation_horizon": 2, "action_horizon": 8, "prediction_horizon": 16},
        "unet": {
            "enabled": True,
            "diffusion_step_embed_dim": 256,
            "down_dims": [256, 512, 1024],
            "kernel_size": 5,
            "n_groups": 8,
        },
        "ema": {"enabled": True, "power": 0.75},
        "ddpm": {
            "enabled": True,
            "num_train_timesteps": 100,
            "num_inference_timesteps": 100,
            "prediction_type": "epsilon",
            **schedule,
        },
        "ddim": {
            "enabled": False,
            "num_train_timesteps": 100,
            "num_inference_timesteps": 10,
            "set_alpha_to_one": True,
            "steps_offset": 0,
            "prediction_type": "epsilon",
            **schedule,
        },
    }


def train_config(config: dict[str, Any], overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """The config a diffusion policy trains with: a sample stacks `observation_horizon`
    frames and `prediction_horizon` actions, and enabling DDIM alone turns DDPM off."""
    ddim_on = cfg.get(overrides or {}, "algo.ddim.enabled", None)
    ddpm_given = cfg.get(overrides or {}, "algo.ddpm.enabled", None)
    if ddim_on and ddpm_given is None:
        config["algo"]["ddpm"]["enabled"] = False
    horizon = config["algo"]["horizon"]
    config["train"]["frame_stack"] = horizon["observation_horizon"]
    config["train"]["seq_length"] = horizon["prediction_horizon"]
    return config


def sample_horizons(config: dict[str, Any]) -> tuple[int, int]:
    """The observation frames and action steps of one training sample, recorded as the
    config's `train.frame_stack` and `train.seq_length` (ValueError for a config that does
    not check)."""
    settings = diffusion_settings(config)
    to, tp = settings.observation_horizon, settings.prediction_horizon
    config["train"].update(frame_stack=to, seq_length=tp)
    return to, tp
