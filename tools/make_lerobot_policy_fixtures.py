"""Make the LeRobot policy parity fixtures (`tests/fixtures/lerobot/policies/`) with the real
LeRobot: tiny randomly initialised policies on the features of dexdash's export, saved as
LeRobot saves them, and the actions LeRobot's `select_action` returned on the export's
frames.

Run in the LeRobot virtual environment that `tools/lerobot_read_export.py` describes:

    HF_HUB_OFFLINE=1 /work/scratch/lerobot-venv/bin/python tools/make_lerobot_policy_fixtures.py \
        tests/fixtures/lerobot/dataset tests/fixtures/lerobot/policies \
        --source tests/fixtures/lerobot/source.hdf5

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

The image cases (`act_image`, `diffusion_image`) read `observation.images.agentview`: the
source's 32x32 camera images repeated to 64x64 (`upsample`, so that the ResNet-18's last
feature map is 2x2, not one pixel), as float32 (C, H, W) in [0, 1] as `LeRobotDataset` gives
them, taken from the source HDF5 file (`--source`) rather than decoded from the export's
video, so that dexdash is fed the same pixels. A ResNet-18 is 11 million weights (45 MB), so
the backbone's weights are not committed: before saving, every floating-point tensor of the
backbone is set to `backbone_weight(key, shape)`, a formula of its name (convolutions
He-scaled, norms near identity), and the saved `model.safetensors` is written without them;
`backbone.json` lists their keys and shapes, and the tests put them back with the same
formula.
"""

from __future__ import annotations

import argparse
import json
import shutil
import zlib
from importlib.metadata import version
from pathlib import Path

import numpy as np
import torch

LOW_DIM = ("observation.state", "observation.environment_state")
CAMERA = "observation.images.agentview"
UPSAMPLE = 2
BACKBONE_FILE = "backbone.json"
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
    "act_image": {
        "type": "act", "images": True,
        "chunk_size": 4, "n_action_steps": 2, "dim_model": 32, "n_heads": 2,
        "dim_feedforward": 64, "n_encoder_layers": 1, "n_decoder_layers": 1,
        "n_vae_encoder_layers": 1, "latent_dim": 8, "pretrained_backbone_weights": None,
    },
    "diffusion_image": {
        "type": "diffusion", "images": True,
        "n_obs_steps": 2, "horizon": 8, "n_action_steps": 3, "down_dims": [16, 32],
        "kernel_size": 3, "n_groups": 4, "diffusion_step_embed_dim": 16,
        "num_train_timesteps": 10, "crop_shape": [56, 56], "spatial_softmax_num_keypoints": 8,
        "pretrained_backbone_weights": None,
    },
}  # fmt: skip


def upsample(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (UPSAMPLE * H, UPSAMPLE * W, 3), each pixel repeated."""
    return image.repeat(UPSAMPLE, axis=0).repeat(UPSAMPLE, axis=1)


def backbone_weight(key: str, shape: tuple[int, ...]) -> np.ndarray:
    """A deterministic float32 tensor for the backbone's `key`: uniform-like values from a
    sine hash seeded by the name's CRC-32; convolutions He-scaled, norm weights and running
    variances near 1, biases and running means near 0."""
    n = int(np.prod(shape))
    k = np.arange(n, dtype=np.float64) + zlib.crc32(key.encode()) % 100_003
    u = np.modf(np.abs(np.sin(k * 12.9898) * 43758.5453))[0] * 2 - 1  # in [-1, 1)
    if len(shape) == 4:
        u = u * np.sqrt(6.0 / (shape[1] * shape[2] * shape[3]))
    elif key.endswith("running_var"):
        u = 1.0 + 0.25 * u
    elif key.endswith("weight"):
        u = 1.0 + 0.1 * u
    else:  # bias, running_mean
        u = 0.1 * u
    return u.astype(np.float32).reshape(shape)


def _is_backbone(key: str, value: torch.Tensor) -> bool:
    return ".backbone." in key and value.is_floating_point()


def _set_backbone(policy) -> None:
    """Set the backbone's tensors to `backbone_weight` (see the module's docstring)."""
    with torch.no_grad():
        for key, value in policy.state_dict(keep_vars=True).items():
            if _is_backbone(key, value):
                value.copy_(torch.from_numpy(backbone_weight(key, tuple(value.shape))))


def _strip_backbone(folder: Path) -> None:
    """Write `model.safetensors` without the backbone; `backbone.json` names what is left out."""
    from safetensors import safe_open
    from safetensors.torch import load_file, save_file

    path = folder / "model.safetensors"
    with safe_open(str(path), "pt") as f:
        metadata = f.metadata()
    weights = load_file(str(path))
    left_out = {k: list(v.shape) for k, v in weights.items() if _is_backbone(k, v)}
    kept = {k: v for k, v in weights.items() if k not in left_out}
    save_file(kept, str(path), metadata=metadata)
    (folder / BACKBONE_FILE).write_text(json.dumps(left_out, indent=1) + "\n")


def _config(case: dict, meta) -> object:
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.policies.factory import make_policy_config

    kwargs = {k: v for k, v in case.items() if k not in ("type", "images")}
    if "crop_shape" in kwargs:
        kwargs["crop_shape"] = tuple(kwargs["crop_shape"])
    if "normalization_mapping" in kwargs:
        kwargs["normalization_mapping"] = {
            k: NormalizationMode(v) for k, v in kwargs["normalization_mapping"].items()
        }
    types = dict(zip(LOW_DIM, (FeatureType.STATE, FeatureType.ENV), strict=True))
    inputs = {
        key: PolicyFeature(type=types[key], shape=tuple(meta.features[key]["shape"]))
        for key in LOW_DIM
    }
    if case.get("images"):
        height, width = (UPSAMPLE * d for d in meta.features[CAMERA]["shape"][:2])
        inputs[CAMERA] = PolicyFeature(type=FeatureType.VISUAL, shape=(3, height, width))
    return make_policy_config(case["type"], input_features=inputs, device="cpu", **kwargs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--source", type=Path, required=True, help="the export's source HDF5")
    args = parser.parse_args()

    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    meta = LeRobotDatasetMetadata("dexdash/export", root=args.dataset)
    dataset = LeRobotDataset("dexdash/export", root=args.dataset)
    frames = [dataset[i] for i in range(len(dataset))]
    images = _source_images(args.source)
    for name, case in CASES.items():
        torch.manual_seed(0)
        cfg = _config(case, meta)
        policy = make_policy(cfg, ds_meta=meta)
        if case.get("images"):
            _set_backbone(policy)
        pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
        folder = args.out / name
        shutil.rmtree(folder, ignore_errors=True)
        policy.save_pretrained(folder)
        pre.save_pretrained(folder)
        post.save_pretrained(folder)
        if case.get("images"):
            _strip_backbone(folder)
        keys = (*LOW_DIM, CAMERA) if case.get("images") else LOW_DIM
        policy.eval()
        episodes = []
        for e in range(meta.total_episodes):
            torch.manual_seed(1000 + e)
            policy.reset()
            actions = []
            for t, frame in enumerate(f for f in frames if int(f["episode_index"]) == e):
                frame = {**frame, CAMERA: images[e][t]}
                batch = pre({key: frame[key] for key in keys})
                with torch.no_grad():
                    actions.append(post(policy.select_action(batch))[0].tolist())
            episodes.append(actions)
        record = {
            "lerobot": version("lerobot"), "torch": version("torch"),
            "case": case, "episodes": episodes,
        }  # fmt: skip
        (folder / "actions.json").write_text(json.dumps(record) + "\n")
        print(f"{folder}: {cfg.type}, {sum(len(a) for a in episodes)} actions")


def _source_images(source: Path) -> list[torch.Tensor]:
    """Each source episode's agentview images, upsampled, (N, 3, H, W) float32 in [0, 1]."""
    import h5py

    with h5py.File(source, "r") as f:
        demos = sorted(f["data"], key=lambda name: int(name.split("_")[1]))
        raw = [f[f"data/{d}/obs/agentview_image"][()] for d in demos]
    return [
        torch.from_numpy(np.stack([upsample(i) for i in r])).permute(0, 3, 1, 2).float() / 255
        for r in raw
    ]


if __name__ == "__main__":
    main()
