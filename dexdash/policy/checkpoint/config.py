"""robomimic-shaped configs: the blocks every algorithm shares, merging and dotted look-ups
(each algorithm's `algo` block is in `dexdash.policy.algos.<name>.config`)."""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

from dexdash.contract import LOW_DIM_OBS_KEYS

ACTION_KEY = "actions"  # robomimic's `train.action_keys` default: the dataset's `actions`

_MISSING = object()


def common_config(algo_name: str) -> dict[str, Any]:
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


def optim_params(optimizer_type: str, schedule: Mapping[str, Any], *, l2: float) -> dict[str, Any]:
    """An `algo.optim_params` block: the policy's optimizer, its learning rate (1e-4, decay
    factor 0.1, then `schedule`'s settings) and its L2 regularisation."""
    return {
        "policy": {
            "optimizer_type": optimizer_type,
            "learning_rate": {"initial": 1e-4, "decay_factor": 0.1, **schedule},
            "regularization": {"L2": l2},
        }
    }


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
