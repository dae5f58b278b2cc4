"""How dexdash observations and actions are named as LeRobot features, both ways.

A LeRobotDataset (and a LeRobot policy trained on one) sees:

- `action` (46,): the action (`dexdash.contract`);
- `observation.state` (46,): `robot0_eef_pos`, `robot0_eef_quat`, `robot0_eef_hand`,
  concatenated in that order;
- `observation.environment_state` (n,): the task's object observations, `object_pos`,
  `object_quat`, then the task's other low-dim keys in sorted order;
- `observation.images.<camera>` (H, W, 3): `<camera>_image`.

`FeatureMap` holds the observation keys behind each feature and their sizes, so that the
export writes the features and a LeRobot policy's inputs are read back from the same map.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dexdash.contract import (
    ACTION_DIM,
    ACTION_SLICES,
    CONTROL_HZ,
    HAND_DOF,
    OBS_EEF_HAND,
    OBS_EEF_POS,
    OBS_EEF_QUAT,
    OBS_OBJECT_POS,
    OBS_OBJECT_QUAT,
    OBS_POINTCLOUD,
    SIDES,
)
from dexdash.errors import DatasetError

__all__ = [
    "ACTION",
    "ACTION_NAMES",
    "ENV_STATE",
    "FPS",
    "IMAGE_PREFIX",
    "STATE",
    "STATE_KEYS",
    "STATE_NAMES",
    "FeatureMap",
    "environment_keys",
]

FPS = int(CONTROL_HZ)
ACTION = "action"
STATE = "observation.state"
ENV_STATE = "observation.environment_state"
IMAGE_PREFIX = "observation.images."
STATE_KEYS = (OBS_EEF_POS, OBS_EEF_QUAT, OBS_EEF_HAND)
_IMAGE_SUFFIX = "_image"
_OBJECT_KEYS = (OBS_OBJECT_POS, OBS_OBJECT_QUAT)


def _action_names() -> tuple[str, ...]:
    """`right_x`, ..., `left_qz`, `right_hand_0`, ..., `left_hand_15`: the 46 dims' names."""
    parts = {
        "pos": ("x", "y", "z"),
        "quat": ("qw", "qx", "qy", "qz"),
        "hand": tuple(f"hand_{k}" for k in range(HAND_DOF)),
    }
    names: list[str] = []
    for slot in ACTION_SLICES:  # in index order: right_pos, left_pos, right_quat, ...
        side, part = slot.split("_")
        names += [f"{side}_{p}" for p in parts[part]]
    return tuple(names)


ACTION_NAMES = _action_names()
# robot0_eef_pos is right xyz then left xyz, and so on: the action's own layout and names.
STATE_NAMES = (
    tuple(f"{side}_{p}" for side in SIDES for p in ("x", "y", "z"))
    + tuple(f"{side}_{p}" for side in SIDES for p in ("qw", "qx", "qy", "qz"))
    + tuple(f"{side}_hand_{k}" for side in SIDES for k in range(HAND_DOF))
)
if len(ACTION_NAMES) != ACTION_DIM or len(STATE_NAMES) != ACTION_DIM:  # pragma: no cover
    raise AssertionError("the action and state names must cover the 46 dims")


def environment_keys(obs_keys: Sequence[str]) -> tuple[str, ...]:
    """The low-dim keys of `obs_keys` behind `observation.environment_state`, in its order:
    `object_pos`, `object_quat`, then the others (not robot state, images or point clouds)
    sorted."""
    others = sorted(
        k
        for k in obs_keys
        if k not in STATE_KEYS
        and k not in _OBJECT_KEYS
        and not k.endswith(_IMAGE_SUFFIX)
        and k != OBS_POINTCLOUD
    )
    return tuple(k for k in _OBJECT_KEYS if k in obs_keys) + tuple(others)


@dataclass(frozen=True)
class FeatureMap:
    """The observation keys behind each LeRobot feature and their sizes (per step)."""

    state_sizes: tuple[int, ...]  # of STATE_KEYS
    env_keys: tuple[str, ...]
    env_sizes: tuple[int, ...]
    cameras: tuple[str, ...]
    image_shapes: tuple[tuple[int, int, int], ...]  # (H, W, 3) per camera

    @classmethod
    def of_observations(cls, obs: Mapping[str, np.ndarray], *, where: str = "") -> FeatureMap:
        """The map of one episode's observations (arrays of N steps)."""
        prefix = f"{where}: " if where else ""
        missing = [k for k in STATE_KEYS if k not in obs]
        if missing:
            have = ", ".join(sorted(obs)) or "(none)"
            raise DatasetError(
                f"{prefix}observation.state needs {', '.join(STATE_KEYS)}; missing "
                f"{', '.join(missing)} (the observations hold: {have})"
            )
        env_keys = environment_keys(list(obs))
        cameras = sorted(k[: -len(_IMAGE_SUFFIX)] for k in obs if k.endswith(_IMAGE_SUFFIX))
        image_shapes = []
        for camera in cameras:
            image = obs[camera + _IMAGE_SUFFIX]
            if image.dtype != np.uint8 or image.ndim != 4 or image.shape[-1] != 3:
                raise DatasetError(
                    f"{prefix}{camera}{_IMAGE_SUFFIX} has dtype {image.dtype} and shape "
                    f"{image.shape}; camera images must be uint8 (N, H, W, 3)"
                )
            image_shapes.append(tuple(int(d) for d in image.shape[1:]))
        for key in (*STATE_KEYS, *env_keys):
            if obs[key].ndim != 2:
                raise DatasetError(
                    f"{prefix}{key} has shape {obs[key].shape}; low-dim observations are (N, d)"
                )
        return cls(
            state_sizes=tuple(int(obs[k].shape[1]) for k in STATE_KEYS),
            env_keys=env_keys,
            env_sizes=tuple(int(obs[k].shape[1]) for k in env_keys),
            cameras=tuple(cameras),
            image_shapes=tuple(image_shapes),  # type: ignore[arg-type]
        )

    @property
    def state_dim(self) -> int:
        return sum(self.state_sizes)

    @property
    def env_dim(self) -> int:
        return sum(self.env_sizes)

    def state_names(self) -> list[str]:
        if self.state_sizes == (6, 8, 2 * HAND_DOF):
            return list(STATE_NAMES)
        sizes = zip(STATE_KEYS, self.state_sizes, strict=True)
        return [f"{key}_{i}" for key, size in sizes for i in range(size)]

    def env_names(self) -> list[str]:
        return [
            f"{key}_{i}" if size > 1 else key
            for key, size in zip(self.env_keys, self.env_sizes, strict=True)
            for i in range(size)
        ]

    def image_features(self) -> dict[str, tuple[int, int, int]]:
        """`observation.images.<camera>` -> (H, W, 3)."""
        return {IMAGE_PREFIX + c: s for c, s in zip(self.cameras, self.image_shapes, strict=True)}

    def to_features(self, obs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Observations (N steps, or one step without the N axis) as LeRobot features:
        state and environment state concatenated, images as they are (H, W, 3 uint8)."""
        features = {STATE: np.concatenate([np.asarray(obs[k]) for k in STATE_KEYS], axis=-1)}
        if self.env_keys:
            features[ENV_STATE] = np.concatenate(
                [np.asarray(obs[k]) for k in self.env_keys], axis=-1
            )
        for camera in self.cameras:
            features[IMAGE_PREFIX + camera] = np.asarray(obs[camera + _IMAGE_SUFFIX])
        return features

    def from_features(self, features: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The observation keys back from LeRobot features (the last axis split)."""
        obs: dict[str, np.ndarray] = {}
        for feature, keys, sizes in (
            (STATE, STATE_KEYS, self.state_sizes),
            (ENV_STATE, self.env_keys, self.env_sizes),
        ):
            if not keys:
                continue
            value = np.asarray(features[feature])
            bounds = np.cumsum((0, *sizes))
            for key, start, stop in zip(keys, bounds[:-1], bounds[1:], strict=True):
                obs[key] = value[..., start:stop]
        for camera in self.cameras:
            obs[camera + _IMAGE_SUFFIX] = np.asarray(features[IMAGE_PREFIX + camera])
        return obs
