"""The observations a training run reads: which keys, which of them are images and point
clouds, their shapes as robomimic records them, and the config's observation blocks for
them (robomimic's image encoder for `rgb` keys)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from dexdash.errors import TrainingError
from dexdash.policy.checkpoint import config as cfg
from dexdash.policy.checkpoint.obs_spec import POINTCLOUD_MARK

__all__ = [
    "RGB_CROP_FRACTION",
    "TrainingKeys",
    "observation_config",
    "requested_keys",
    "rgb_encoder",
    "split_keys",
]

RGB_CROP_FRACTION = 0.9  # robomimic's image templates crop 76 of 84 pixels


def rgb_encoder(height: int, width: int) -> dict[str, Any]:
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
    return POINTCLOUD_MARK in key and len(frame_shape) == 2


@dataclass(frozen=True)
class TrainingKeys:
    """The observation keys of a run: as asked (`keys`), in robomimic's feature order
    (`features`, sorted), split into images, point clouds and low-dim ones, with each
    key's frame shape in the dataset and its shape as robomimic records it (`shapes`:
    images channels first)."""

    keys: tuple[str, ...]
    features: tuple[str, ...]
    frame_shapes: dict[str, tuple[int, ...]]
    rgb: tuple[str, ...]
    clouds: tuple[str, ...]
    low_dim: tuple[str, ...]

    @property
    def shapes(self) -> dict[str, list[int]]:
        frames = self.frame_shapes
        return {
            k: [frames[k][2], *frames[k][:2]] if k in self.rgb else list(frames[k])
            for k in self.features
        }


def requested_keys(
    obs_keys: Sequence[str] | None, overrides: Mapping[str, Any] | None
) -> list[str] | None:
    """The keys asked for: `obs_keys`, else the overrides' low_dim and rgb keys; None: the
    dataset's low-dim ones."""
    if obs_keys is not None:
        return list(obs_keys)
    given = cfg.get(overrides or {}, "observation.modalities.obs", None) or {}
    named = [k for m in ("low_dim", "rgb") for k in given.get(m) or ()]
    return named or None


def split_keys(keys: Sequence[str], episodes: Sequence[Any]) -> TrainingKeys:
    """The `TrainingKeys` of `keys` as the first episode records them."""
    # robomimic concatenates features in the sorted order of the keys (`all_shapes`).
    features = sorted(keys)
    frame_shapes = {k: tuple(episodes[0].obs[k].shape[1:]) for k in features}
    rgb = [k for k in features if _is_image(k, frame_shapes[k])]
    clouds = [k for k in features if _is_cloud(k, frame_shapes[k])]
    low_dim = [k for k in features if k not in rgb and k not in clouds]
    return TrainingKeys(
        tuple(keys), tuple(features), frame_shapes, tuple(rgb), tuple(clouds), tuple(low_dim)
    )


def observation_config(
    config: dict[str, Any], keys: TrainingKeys, overrides: Mapping[str, Any] | None
) -> None:
    """Set `config`'s obs modalities to `keys` (DexCap: clouds are low_dim) and, for images,
    robomimic's image encoder of their size (merged with the overrides' `rgb` encoder)."""
    modalities = config["observation"]["modalities"]["obs"]
    modalities["low_dim"] = [k for k in keys.keys if k not in keys.rgb]
    modalities["rgb"] = [k for k in keys.keys if k in keys.rgb]
    if keys.rgb:
        sizes = {keys.frame_shapes[k][:2] for k in keys.rgb}
        if len(sizes) > 1:
            raise TrainingError(f"images of several sizes {sorted(sizes)}; record one size")
        ((height, width),) = sizes
        config["observation"]["encoder"]["rgb"] = cfg.merge(
            rgb_encoder(height, width),
            cfg.get(overrides or {}, "observation.encoder.rgb", None) or {},
        )
