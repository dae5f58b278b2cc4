"""The observation interface of a checkpoint: which obs keys, their sizes, how they are
normalised and encoded, and what the env must render for them.

Low-dim keys are normalised and concatenated as they are. Vision keys go through the
encoders of `dexdash.policy.nn.encoders` (a torch module, `dexdash.policy.nn.obs_encoder`):

- `rgb` keys (`<camera>_image`, uint8 H x W x 3 in the env and the dataset): robomimic's
  `VisualCore`, with the config's `observation.encoder.rgb` settings;
- keys whose name contains `pointcloud` and whose weights are a PointNet's (DexCap lists
  them among the `low_dim` keys; its encoder picks PointNet by the name): (N, 6) points.

Features are concatenated in the key order of `shape_metadata["all_shapes"]` (robomimic
writes it sorted), low-dim and vision keys interleaved, as robomimic's
`ObservationEncoder` does. Torch-free, so a server checks a checkpoint from its metadata
(`dexdash.policy.checkpoint.weights` loads the weights into a network).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from dexdash.errors import CheckpointError
from dexdash.policy.algos import ALGOS
from dexdash.policy.checkpoint import config as cfg
from dexdash.policy.checkpoint.file import OBS_MODALITIES, Checkpoint
from dexdash.policy.checkpoint.normalize import (
    ActionNormalizer,
    ObsNormalizer,
    flat_obs,
    obs_normalizer,
)

__all__ = [
    "POINTCLOUD_MARK",
    "ObsSpec",
    "PointCloudSettings",
    "RgbSettings",
    "VisionKey",
    "action_normalizer",
    "feature_keys",
    "obs_spec",
]

POINTCLOUD_MARK = "pointcloud"  # DexCap: a key with this in its name is a point cloud
POINTNET_MAX_POINTS = 1000  # DexCap's PointNet keeps at most this many points
POINTNET_OUTPUT_DIM = 64  # DexCap's PointNet(6 -> 32-64-128-256 -> 64)
POINTNET_LAYERS = (32, 64, 128, 256)
POINTNET_INPUT_DIM = 6


@dataclass(frozen=True)
class RgbSettings:
    """robomimic's `VisualCore` (ResNet18Conv backbone) and `CropRandomizer` for one key."""

    crop: tuple[int, int] | None  # (height, width) of the centre crop at evaluation
    pool: str | None  # "SpatialSoftmax", "SpatialMeanPool" or None
    num_kp: int | None
    temperature: float
    learnable_temperature: bool
    feature_dimension: int | None
    group_norm: bool  # robomimic's diffusion policy swaps BatchNorm for GroupNorm

    def output_dim(self, shape: tuple[int, ...]) -> int:
        if self.feature_dimension is not None:
            return int(self.feature_dimension)
        height, width = self.crop or shape[1:]
        channels, h, w = 512, -(-height // 32), -(-width // 32)
        if self.pool == "SpatialSoftmax":
            return 2 * (self.num_kp or channels)
        if self.pool == "SpatialMeanPool":
            return channels
        return channels * h * w


@dataclass(frozen=True)
class PointCloudSettings:
    """DexCap's `PointNet` for one key."""

    input_dim: int = POINTNET_INPUT_DIM
    layer_dims: tuple[int, ...] = POINTNET_LAYERS
    output_dim: int = POINTNET_OUTPUT_DIM
    max_points: int = POINTNET_MAX_POINTS


@dataclass(frozen=True)
class VisionKey:
    """One vision observation: its key, kind, shape as the checkpoint records it (rgb:
    (3, H, W), robomimic's processed shape; point cloud: (N, C)) and its encoder."""

    key: str
    kind: Literal["rgb", "pointcloud"]
    shape: tuple[int, ...]
    settings: RgbSettings | PointCloudSettings

    @property
    def output_dim(self) -> int:
        if isinstance(self.settings, RgbSettings):
            return self.settings.output_dim(self.shape)
        return self.settings.output_dim


@dataclass(frozen=True, eq=False)
class ObsSpec:
    """Observation keys, their sizes, their encoders and the obs/action normalisers.

    `obs_keys` are the low-dim keys in feature order; `vision` the image and point-cloud
    keys; `order` every key in feature order. `obs_dim` is the size of the encoded features
    (what the policy's MLP or UNet conditioning reads).
    """

    obs_keys: tuple[str, ...]
    obs_dims: dict[str, int]
    obs_normalizer: ObsNormalizer
    action_normalizer: ActionNormalizer
    vision: tuple[VisionKey, ...] = ()
    order: tuple[str, ...] = field(default=())

    @property
    def lowdim_dim(self) -> int:
        return sum(self.obs_dims.values())

    @property
    def obs_dim(self) -> int:
        return self.lowdim_dim + sum(v.output_dim for v in self.vision)

    @property
    def has_pointcloud(self) -> bool:
        return any(v.kind == "pointcloud" for v in self.vision)

    def features(self, obs: Mapping[str, Any]) -> np.ndarray:
        """The normalised, concatenated low-dim features (lowdim_dim,) float32 of one
        observation (the whole input of a low-dim policy)."""
        return self.obs_normalizer.normalize(flat_obs(obs, self.obs_keys, self.obs_dims))

    def vision_inputs(
        self, obs: Mapping[str, Any], rng: np.random.Generator | None = None
    ) -> dict[str, np.ndarray]:
        """The vision arrays of one observation, checked: images uint8 (H, W, 3) as the env
        renders them (the encoder scales them to [0, 1] and moves channels first, as
        robomimic's `process_obs`), point clouds float32 (n, C) with at most
        `max_points` points, subsampled from `rng` (a generator seeded per episode)."""
        out: dict[str, np.ndarray] = {}
        for v in self.vision:
            if v.key not in obs:
                raise ValueError(
                    f"observation lacks key {v.key!r} the policy needs; "
                    f"it has: {', '.join(sorted(obs)) or '(none)'}"
                )
            value = np.asarray(obs[v.key])
            if v.kind == "rgb":
                expected = (v.shape[1], v.shape[2], v.shape[0])
                if value.shape != expected or value.dtype != np.uint8:
                    raise ValueError(
                        f"observation {v.key!r} is {value.dtype} {value.shape}; the policy "
                        f"reads uint8 images of shape {expected} (H, W, C)"
                    )
                out[v.key] = value
                continue
            assert isinstance(v.settings, PointCloudSettings)
            channels = v.settings.input_dim
            if value.ndim != 2 or value.shape[1] != channels or len(value) == 0:
                raise ValueError(
                    f"observation {v.key!r} has shape {value.shape}; the policy reads a cloud "
                    f"of (n, {channels}) points (xyz + rgb), n >= 1"
                )
            if len(value) > v.settings.max_points:
                if rng is None:
                    raise ValueError(f"{v.key!r}: subsampling a cloud needs a generator")
                keep = rng.choice(len(value), size=v.settings.max_points, replace=False)
                value = value[np.sort(keep)]
            out[v.key] = value.astype(np.float32, copy=False)
        return out


def _modality_keys(ckpt: Checkpoint) -> dict[str, list[str]]:
    """The config's obs keys by modality; CheckpointError for goals, depth and scans."""
    goal = cfg.get(ckpt.config, "observation.modalities.goal", None) or {}
    goal_keys = [k for keys in goal.values() for k in keys or ()]
    if goal_keys:
        raise CheckpointError(
            ckpt.path,
            f"reads goal observations ({', '.join(goal_keys)}); dexdash policies are not "
            "goal-conditioned",
        )
    modalities = cfg.get(ckpt.config, "observation.modalities.obs", None) or {}
    for modality, keys in modalities.items():
        if keys and modality not in ("low_dim", "rgb"):
            raise CheckpointError(
                ckpt.path,
                f"reads {modality} observations ({', '.join(keys)}); dexdash policies read "
                f"low_dim, rgb and point clouds (of {', '.join(OBS_MODALITIES)})",
            )
    return {m: list(keys or ()) for m, keys in modalities.items()}


def feature_keys(ckpt: Checkpoint) -> tuple[str, ...]:
    """The obs keys in the order their features are concatenated: robomimic's, the key order
    of `shape_metadata["all_shapes"]` (which robomimic writes sorted), restricted to the
    config's observation keys; the config's order when the metadata has no shapes."""
    keys = ckpt.obs_keys
    shapes = ckpt.shape_metadata.get("all_shapes")
    if not shapes:
        return keys
    for key in keys:
        ckpt.obs_shape(key)  # a key the policy reads without a recorded shape is an error
    return tuple(k for k in shapes if k in keys)


def _unsupported(ckpt: Checkpoint, what: str, value: Any, supported: str) -> CheckpointError:
    return CheckpointError(
        ckpt.path, f"observation.encoder.rgb: {what} is {value!r}; dexdash supports {supported}"
    )


def _randomizers(encoder: Mapping[str, Any]) -> list[tuple[Any, Mapping[str, Any]]]:
    classes = encoder.get("obs_randomizer_class")
    kwargs = encoder.get("obs_randomizer_kwargs") or {}
    classes = classes if isinstance(classes, list) else [classes]
    kwargs = kwargs if isinstance(kwargs, list) else [kwargs] * len(classes)
    return [(c, k or {}) for c, k in zip(classes, kwargs, strict=False) if c is not None]


def rgb_settings(ckpt: Checkpoint, shape: tuple[int, ...]) -> RgbSettings:
    """The `VisualCore` + `CropRandomizer` of the config's `observation.encoder.rgb`, with
    robomimic's defaults where it says nothing; CheckpointError naming what is not
    supported (another backbone, coordinate convs, keypoint variances, position encoding)."""
    encoder = cfg.get(ckpt.config, "observation.encoder.rgb", None) or {}
    core_class = encoder.get("core_class", "VisualCore")
    if core_class != "VisualCore":
        raise _unsupported(ckpt, "core_class", core_class, "VisualCore")
    core = encoder.get("core_kwargs") or {}
    backbone = core.get("backbone_class", "ResNet18Conv")
    if backbone != "ResNet18Conv":
        raise _unsupported(ckpt, "core_kwargs.backbone_class", backbone, "ResNet18Conv")
    if (core.get("backbone_kwargs") or {}).get("input_coord_conv"):
        raise _unsupported(ckpt, "backbone_kwargs.input_coord_conv", True, "False")
    if not core.get("flatten", True):
        raise _unsupported(ckpt, "core_kwargs.flatten", False, "True")
    pool = core.get("pool_class", "SpatialSoftmax")
    if pool not in ("SpatialSoftmax", "SpatialMeanPool", None):
        raise _unsupported(ckpt, "pool_class", pool, "SpatialSoftmax, SpatialMeanPool or None")
    pool_kwargs = core.get("pool_kwargs") or {}
    if pool_kwargs.get("output_variance"):
        raise _unsupported(ckpt, "pool_kwargs.output_variance", True, "False")
    crop = None
    for rand_class, kwargs in _randomizers(encoder):
        if rand_class != "CropRandomizer":
            raise _unsupported(ckpt, "obs_randomizer_class", rand_class, "CropRandomizer or None")
        if kwargs.get("pos_enc"):
            raise _unsupported(ckpt, "obs_randomizer_kwargs.pos_enc", True, "False")
        crop = (int(kwargs.get("crop_height", 76)), int(kwargs.get("crop_width", 76)))
        if crop[0] > shape[1] or crop[1] > shape[2]:
            raise CheckpointError(
                ckpt.path,
                f"crop {crop[0]}x{crop[1]} is larger than the {shape[1]}x{shape[2]} images",
            )
    num_kp = pool_kwargs.get("num_kp", 32)
    return RgbSettings(
        crop=crop,
        pool=pool,
        num_kp=None if num_kp is None else int(num_kp),
        temperature=float(pool_kwargs.get("temperature", 1.0)),
        learnable_temperature=bool(pool_kwargs.get("learnable_temperature", False)),
        feature_dimension=core.get("feature_dimension", 64),
        group_norm=ALGOS[ckpt.algo_name].group_norm,
    )


def _vision_key(ckpt: Checkpoint, key: str, modality: str) -> VisionKey | None:
    shape = ckpt.obs_shape(key)
    if modality == "rgb":
        if len(shape) != 3 or shape[0] != 3:
            raise CheckpointError(
                ckpt.path, f"rgb obs {key!r} has shape {list(shape)}; expected [3, H, W]"
            )
        return VisionKey(key, "rgb", shape, rgb_settings(ckpt, shape))
    if POINTCLOUD_MARK in key and len(shape) == 2:
        settings = PointCloudSettings()
        if shape[1] != settings.input_dim:
            raise CheckpointError(
                ckpt.path,
                f"point-cloud obs {key!r} has shape {list(shape)}; DexCap's PointNet reads "
                f"[N, {settings.input_dim}] (xyz + rgb)",
            )
        return VisionKey(key, "pointcloud", shape, settings)
    return None


def action_normalizer(ckpt: Checkpoint) -> ActionNormalizer:
    """robomimic 0.5's action map from `action_normalization_stats`, its keys concatenated in
    `train.action_keys` order (identity when there are no stats: robomimic 0.3 and 0.4)."""
    stats = ckpt.action_normalization_stats
    if not stats:
        return ActionNormalizer.identity(ckpt.action_dim)
    action_keys = list(cfg.get(ckpt.config, "train.action_keys", None) or [cfg.ACTION_KEY])
    missing = [k for k in action_keys if k not in stats]
    if missing:
        if len(stats) == 1 and action_keys == [cfg.ACTION_KEY]:
            action_keys = list(stats)  # one action vector, under another name
        else:
            raise CheckpointError(
                ckpt.path,
                f"action_normalization_stats has keys {', '.join(stats)}; train.action_keys "
                f"names {', '.join(missing)} too",
            )
    action_config = cfg.get(ckpt.config, "train.action_config", None) or {}
    parts = []
    for key in action_keys:
        fmt = (action_config.get(key) or {}).get("format")
        if fmt is not None:
            raise CheckpointError(
                ckpt.path,
                f"train.action_config[{key!r}].format is {fmt!r}: robomimic converts that "
                "action at run time, which dexdash does not; supported: plain action vectors",
            )
        try:
            parts.append(ActionNormalizer.from_stats(stats[key]))
        except ValueError as exc:
            raise CheckpointError(
                ckpt.path, f"action_normalization_stats[{key!r}]: {exc}"
            ) from None
    normalizer = ActionNormalizer.concat(parts)
    if normalizer.dim != ckpt.action_dim:
        raise CheckpointError(
            ckpt.path,
            f"action_normalization_stats have {normalizer.dim} dims in all; actions have "
            f"{ckpt.action_dim}",
        )
    return normalizer


def obs_spec(ckpt: Checkpoint) -> ObsSpec:
    """The `ObsSpec` of a checkpoint; CheckpointError for inputs dexdash cannot encode, bad
    stats, or no observations at all."""
    modalities = _modality_keys(ckpt)
    modality_of = {k: m for m, keys in modalities.items() for k in keys}
    order = feature_keys(ckpt)
    if not order:
        raise CheckpointError(ckpt.path, "the config names no observation keys")
    vision: list[VisionKey] = []
    low: list[str] = []
    for key in order:
        found = _vision_key(ckpt, key, modality_of.get(key, "low_dim"))
        if found is None:
            low.append(key)
        else:
            vision.append(found)
    stats = ckpt.obs_normalization_stats or {}
    normalised_vision = [v.key for v in vision if v.key in stats]
    if normalised_vision:
        raise CheckpointError(
            ckpt.path,
            f"obs_normalization_stats normalise {', '.join(normalised_vision)}; dexdash "
            "normalises low-dim observations only",
        )
    dims = {k: ckpt.obs_dim(k) for k in low}
    try:
        obs_norm = obs_normalizer(low, dims, stats, float64_first=ckpt.robomimic_version == "0.3")
    except ValueError as exc:
        raise CheckpointError(ckpt.path, f"obs_normalization_stats: {exc}") from None
    return ObsSpec(tuple(low), dims, obs_norm, action_normalizer(ckpt), tuple(vision), order)


def env_kwargs_for_obs(
    config: Mapping[str, Any], shape_metadata: Mapping[str, Any], *, where: Any = ""
) -> dict[str, Any]:
    """The env kwargs that make the env render what a policy reads, and nothing more: its
    cameras at the images' size (`<camera>_image` keys), the point cloud with the number of
    points it was trained on, no camera and no cloud for a low-dim policy. CheckpointError
    for a camera the env does not have (naming those it has) or images of several sizes."""
    from dexdash.contract import CAMERAS, OBS_POINTCLOUD, image_obs_key

    modalities = cfg.get(config, "observation.modalities.obs", None) or {}
    shapes = shape_metadata.get("all_shapes") or {}
    keys = [k for ks in modalities.values() for k in ks or ()]
    rgb_keys = list(modalities.get("rgb") or ())
    by_key = {image_obs_key(c): c for c in CAMERAS}
    unknown = [k for k in rgb_keys if k not in by_key]
    if unknown:
        raise CheckpointError(
            where,
            f"reads images {', '.join(map(repr, unknown))}; the env's cameras give "
            f"{', '.join(by_key)} (cameras {', '.join(CAMERAS)})",
        )
    kwargs: dict[str, Any] = {"camera_names": [by_key[k] for k in rgb_keys], "pointcloud": False}
    sizes = {tuple(int(d) for d in shapes[k][1:]) for k in rgb_keys if k in shapes}
    if len(sizes) > 1:
        raise CheckpointError(
            where, f"reads images of several sizes {sorted(sizes)}; the env renders one size"
        )
    if sizes:
        ((height, width),) = sizes
        kwargs.update(camera_height=height, camera_width=width)
    clouds = [k for k in keys if POINTCLOUD_MARK in k and len(shapes.get(k) or ()) == 2]
    if clouds:
        if clouds != [OBS_POINTCLOUD]:
            raise CheckpointError(
                where,
                f"reads point clouds {', '.join(map(repr, clouds))}; the env gives one, "
                f"{OBS_POINTCLOUD!r}",
            )
        kwargs.update(pointcloud=True, pointcloud_points=int(shapes[OBS_POINTCLOUD][0]))
    return kwargs
