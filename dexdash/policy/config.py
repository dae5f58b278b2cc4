"""robomimic-shaped training configs: defaults per algorithm, merging and dotted look-ups."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from dexdash.errors import UnknownNameError
from dexdash.sim.constants import LOW_DIM_OBS_KEYS

DIFFUSION_POLICY = "diffusion_policy"
BC = "bc"
TRAINABLE_ALGOS = (BC, DIFFUSION_POLICY)

_MISSING = object()


def _common(algo_name: str) -> dict[str, Any]:
    return {
        "algo_name": algo_name,
        "experiment": {
            "name": f"dexdash_{algo_name}",
            "rollout": {"enabled": False, "n": 10, "horizon": 400},
        },
        "train": {
            "data": None,
            "output_dir": None,
            "num_epochs": 1,
            "batch_size": 256,
            "seed": 0,
            "frame_stack": 1,
            "seq_length": 1,
            "pad_frame_stack": True,
            "pad_seq_length": True,
            "hdf5_normalize_obs": True,
            "cuda": True,
        },
        "observation": {
            "modalities": {
                "obs": {"low_dim": list(LOW_DIM_OBS_KEYS), "rgb": [], "depth": [], "scan": []},
                "goal": {"low_dim": [], "rgb": [], "depth": [], "scan": []},
            },
        },
    }


def _diffusion_algo() -> dict[str, Any]:
    schedule = {"beta_schedule": "squaredcos_cap_v2", "clip_sample": True}
    return {
        "optim_params": {
            "policy": {
                "optimizer_type": "adamw",
                "learning_rate": {"initial": 1e-4},
                "regularization": {"L2": 1e-6},
            }
        },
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


def _bc_algo() -> dict[str, Any]:
    return {
        "optim_params": {
            "policy": {
                "optimizer_type": "adam",
                "learning_rate": {"initial": 1e-4},
                "regularization": {"L2": 0.0},
            }
        },
        "actor_layer_dims": [1024, 1024],
    }


def default_config(algo_name: str) -> dict[str, Any]:
    """The full default config of a trainable algorithm (`bc` or `diffusion_policy`)."""
    if algo_name == DIFFUSION_POLICY:
        config = _common(algo_name)
        config["algo"] = _diffusion_algo()
        horizon = config["algo"]["horizon"]
        config["train"]["frame_stack"] = horizon["observation_horizon"]
        config["train"]["seq_length"] = horizon["prediction_horizon"]
        return config
    if algo_name == BC:
        config = _common(algo_name)
        config["algo"] = _bc_algo()
        return config
    raise UnknownNameError("algorithm", algo_name, TRAINABLE_ALGOS)


def merge(base: Mapping[str, Any], overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """A deep copy of `base` with `overrides` merged in (nested dicts merge, the rest replaces)."""
    merged = copy.deepcopy(dict(base))
    for key, value in (overrides or {}).items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge(merged[key], value)
        else:
            merged[key] = copy.deepcopy(value)
    return merged


def get(config: Mapping[str, Any], dotted: str, default: Any = _MISSING) -> Any:
    """`config["a"]["b"]` for `dotted="a.b"`; `default` when a level is missing."""
    node: Any = config
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            if default is _MISSING:
                raise KeyError(f"config has no {dotted!r} (missing {part!r})")
            return default
        node = node[part]
    return node


def bc_layer_dims(config: Mapping[str, Any]) -> list[int]:
    """`algo.actor_layer_dims` of a bc config (robomimic's default when missing); ValueError
    when empty."""
    default = default_config(BC)["algo"]["actor_layer_dims"]
    dims = [int(d) for d in get(config, "algo.actor_layer_dims", default)]
    if not dims:
        raise ValueError("algo.actor_layer_dims is empty; give at least one hidden width")
    return dims
