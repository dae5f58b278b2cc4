"""robomimic-shaped training configs: defaults per algorithm, merging and dotted look-ups."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from dexdash.contract import LOW_DIM_OBS_KEYS
from dexdash.errors import UnknownNameError

DIFFUSION_POLICY = "diffusion_policy"
BC = "bc"
TRAINABLE_ALGOS = (BC, DIFFUSION_POLICY)

ACTION_KEY = "actions"  # robomimic's `train.action_keys` default: the dataset's `actions`

_MISSING = object()


def _common(algo_name: str) -> dict[str, Any]:
    """Every block robomimic 0.5's `train.py` writes besides `algo` (its `config.dump()`), with
    dexdash's defaults where they differ from robomimic's (obs normalisation on, min_max
    actions, 400-step rollouts)."""
    return {
        "algo_name": algo_name,
        "experiment": {
            "name": f"dexdash_{algo_name}",
            "validate": False,
            "logging": {
                "terminal_output_to_txt": False,
                "log_tb": False,
                "log_wandb": False,
                "wandb_proj_name": "debug",
            },
            "save": {
                "enabled": True,
                "every_n_seconds": None,
                "every_n_epochs": None,
                "epochs": [],
                "on_best_validation": False,
                "on_best_rollout_return": False,
                "on_best_rollout_success_rate": False,
            },
            "epoch_every_n_steps": None,
            "validation_epoch_every_n_steps": 10,
            "env": None,
            "additional_envs": None,
            "render": False,
            "render_video": False,
            "keep_all_videos": False,
            "video_skip": 5,
            "rollout": {
                "enabled": False,
                "n": 10,
                "horizon": 400,
                "rate": 50,
                "warmstart": 0,
                "terminate_on_success": True,
            },
            "env_meta_update_dict": {},
            "ckpt_path": None,
        },
        "train": {
            "data": None,
            "output_dir": None,
            "normalize_weights_by_ds_size": False,
            "num_data_workers": 0,
            "hdf5_cache_mode": "all",
            "hdf5_use_swmr": True,
            "hdf5_load_next_obs": False,
            "hdf5_normalize_obs": True,
            "hdf5_filter_key": None,
            "hdf5_validation_filter_key": None,
            "seq_length": 1,
            "pad_seq_length": True,
            "frame_stack": 1,
            "pad_frame_stack": True,
            "dataset_keys": ["actions", "rewards", "dones"],
            "action_keys": [ACTION_KEY],
            # Absolute 46-dim actions (poses and joint angles, not deltas): min_max maps each
            # dim onto robomimic's [-1, 1], which BC's tanh and DP's clipping cover.
            "action_config": {ACTION_KEY: {"normalization": "min_max"}},
            "goal_mode": None,
            "cuda": True,
            "batch_size": 256,
            "num_epochs": 1,
            "seed": 0,
            "max_grad_norm": None,
        },
        "observation": {
            "modalities": {
                "obs": {"low_dim": list(LOW_DIM_OBS_KEYS), "rgb": [], "depth": [], "scan": []},
                "goal": {"low_dim": [], "rgb": [], "depth": [], "scan": []},
            },
            "encoder": {
                "low_dim": _encoder(None),
                "rgb": _encoder("VisualCore"),
                "depth": _encoder("VisualCore"),
                "scan": _encoder("ScanCore"),
            },
        },
        "meta": {"hp_base_config_file": None, "hp_keys": [], "hp_values": []},
    }


def _encoder(core_class: str | None) -> dict[str, Any]:
    return {
        "core_class": core_class,
        "core_kwargs": {},
        "obs_randomizer_class": None,
        "obs_randomizer_kwargs": {},
    }


def _diffusion_algo() -> dict[str, Any]:
    schedule = {"beta_schedule": "squaredcos_cap_v2", "clip_sample": True}
    return {
        "optim_params": {
            "policy": {
                "optimizer_type": "adamw",
                # A constant rate (multistep without milestones); robomimic's template
                # decays it on a cosine ("scheduler_type": "cosine", 500 warmup steps).
                "learning_rate": {
                    "initial": 1e-4,
                    "decay_factor": 0.1,
                    "step_every_batch": True,
                    "scheduler_type": "multistep",
                    "num_cycles": 0.5,
                    "warmup_steps": 0,
                    "epoch_schedule": [],
                },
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
    low_noise = {"std_activation": "softplus", "low_noise_eval": True}
    return {
        "optim_params": {
            "policy": {
                "optimizer_type": "adam",
                "learning_rate": {
                    "initial": 1e-4,
                    "decay_factor": 0.1,
                    "epoch_schedule": [],
                    "scheduler_type": "multistep",
                },
                "regularization": {"L2": 0.0},
            }
        },
        "loss": {"l2_weight": 1.0, "l1_weight": 0.0, "cos_weight": 0.0},
        "actor_layer_dims": [1024, 1024],
        "gaussian": {
            "enabled": False,
            "fixed_std": False,
            "init_std": 0.1,
            "min_std": 0.01,
            **low_noise,
        },
        "gmm": {"enabled": False, "num_modes": 5, "min_std": 0.0001, **low_noise},
        "vae": {"enabled": False},
        "rnn": {
            "enabled": False,
            "horizon": 10,
            "hidden_dim": 400,
            "rnn_type": "LSTM",
            "num_layers": 2,
            "open_loop": False,
            "kwargs": {"bidirectional": False},
        },
        "transformer": {"enabled": False},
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


def bc_layer_dims(config: Mapping[str, Any], *, allow_empty: bool = False) -> list[int]:
    """`algo.actor_layer_dims` of a bc config (robomimic's default when missing); ValueError
    when empty, unless `allow_empty` (BC-RNN: the RNN's output feeds the head directly)."""
    default = default_config(BC)["algo"]["actor_layer_dims"]
    dims = [int(d) for d in get(config, "algo.actor_layer_dims", default)]
    if not dims and not allow_empty:
        raise ValueError("algo.actor_layer_dims is empty; give at least one hidden width")
    return dims
