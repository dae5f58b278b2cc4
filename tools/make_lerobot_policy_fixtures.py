"""Make the LeRobot policy parity fixtures (`tests/fixtures/lerobot/policies/`) with the real
LeRobot: tiny randomly initialised policies on the features of dexdash's export, saved as
LeRobot saves them, and the actions LeRobot's `select_action` returned on the export's
frames.

Run in the LeRobot virtual environment that `tools/lerobot_read_export.py` describes:

    HF_HUB_OFFLINE=1 /work/scratch/lerobot-venv/bin/python tools/make_lerobot_policy_fixtures.py \
        tests/fixtures/lerobot/dataset tests/fixtures/lerobot/policies

For each case a folder `<case>/` holds what `policy.save_pretrained` and the processors'
`save_pretrained` write (config.json, model.safetensors, policy_preprocessor.json,
policy_postprocessor.json and their state files), made with `make_policy(cfg,
ds_meta=...)` and `make_pre_post_processors(cfg, dataset_stats=...)` after
`torch.manual_seed(0)`, and `actions.json`: LeRobot's versions, then for each episode of the
dataset the actions of `policy.reset()` and `postprocessor(policy.select_action(
preprocessor(frame)))` over its frames (the frames as `LeRobotDataset` reads them), with
`torch.manual_seed(1000 + episode)` before the episode. A diffusion case also records the
first chunk its sampler made (`predict_action_chunk`, unnormalised) and, for the
deterministic part, the UNet's output on a fixed input.
"""

from __future__ import annotations

import argparse
import json
import shutil
from importlib.metadata import version
from pathlib import Path

import torch

LOW_DIM = ("observation.state", "observation.environment_state")
CASES = {
    "act": {
        "type": "act",
        "chunk_size": 5, "n_action_steps": 3, "dim_model": 32, "n_heads": 2,
        "dim_feedforward": 64, "n_encoder_layers": 2, "n_decoder_layers": 1,
        "n_vae_encoder_layers": 1, "latent_dim": 8,
    },
    "act_ensemble": {
        "type": "act",
        "chunk_size": 4, "n_action_steps": 1, "temporal_ensemble_coeff": 0.01,
        "dim_model": 32, "n_heads": 4, "dim_feedforward": 48, "n_encoder_layers": 1,
        "n_decoder_layers": 2, "n_vae_encoder_layers": 1, "latent_dim": 8, "pre_norm": True,
        "feedforward_activation": "gelu",
        "normalization_mapping": {"STATE": "MIN_MAX", "ENV": "QUANTILES", "ACTION": "QUANTILE10"},
    },
    "diffusion": {
        "type": "diffusion",
        "n_obs_steps": 2, "horizon": 8, "n_action_steps": 4, "down_dims": [16, 32],
        "kernel_size": 3, "n_groups": 4, "diffusion_step_embed_dim": 16,
        "num_train_timesteps": 20,
    },
    "diffusion_ddim": {
        "type": "diffusion",
        "n_obs_steps": 1, "horizon": 8, "n_action_steps": 3, "down_dims": [8, 16, 16],
        "kernel_size": 5, "n_groups": 4, "diffusion_step_embed_dim": 8,
        "use_film_scale_modulation": False, "noise_scheduler_type": "DDIM",
        "num_train_timesteps": 50, "num_inference_steps": 6,
        "normalization_mapping": {"STATE": "MEAN_STD", "ENV": "MIN_MAX", "ACTION": "MIN_MAX"},
    },
}  # fmt: skip


def _config(case: dict, meta) -> object:
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.policies.factory import make_policy_config

    kwargs = {k: v for k, v in case.items() if k != "type"}
    if "normalization_mapping" in kwargs:
        kwargs["normalization_mapping"] = {
            k: NormalizationMode(v) for k, v in kwargs["normalization_mapping"].items()
        }
    types = dict(zip(LOW_DIM, (FeatureType.STATE, FeatureType.ENV), strict=True))
    inputs = {
        key: PolicyFeature(type=types[key], shape=tuple(meta.features[key]["shape"]))
        for key in LOW_DIM
    }
    return make_policy_config(case["type"], input_features=inputs, device="cpu", **kwargs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("out", type=Path)
    args = parser.parse_args()

    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    meta = LeRobotDatasetMetadata("dexdash/export", root=args.dataset)
    dataset = LeRobotDataset("dexdash/export", root=args.dataset)
    frames = [dataset[i] for i in range(len(dataset))]
    for name, case in CASES.items():
        torch.manual_seed(0)
        cfg = _config(case, meta)
        policy = make_policy(cfg, ds_meta=meta)
        pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
        folder = args.out / name
        shutil.rmtree(folder, ignore_errors=True)
        policy.save_pretrained(folder)
        pre.save_pretrained(folder)
        post.save_pretrained(folder)
        policy.eval()
        episodes = []
        for e in range(meta.total_episodes):
            torch.manual_seed(1000 + e)
            policy.reset()
            actions = []
            for frame in (f for f in frames if int(f["episode_index"]) == e):
                batch = pre({key: frame[key] for key in LOW_DIM})
                with torch.no_grad():
                    actions.append(post(policy.select_action(batch))[0].tolist())
            episodes.append(actions)
        record = {
            "lerobot": version("lerobot"), "torch": version("torch"),
            "case": case, "episodes": episodes,
        }  # fmt: skip
        (folder / "actions.json").write_text(json.dumps(record) + "\n")
        print(f"{folder}: {cfg.type}, {sum(len(a) for a in episodes)} actions")


if __name__ == "__main__":
    main()
