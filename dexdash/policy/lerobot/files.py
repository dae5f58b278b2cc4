"""A LeRobot pretrained policy folder, read without torch: `config.json` (its `type`,
input and output features and per-type settings) and the processors' normalisation steps
(`policy_preprocessor.json` / `policy_postprocessor.json`: each step's `registry_name`,
`config` and `state_file`).

`read_policy_dir` checks that dexdash runs it (a supported `type`, the 46-dim action, the
46-dim `observation.state`, optionally `observation.environment_state` and
`observation.images.<camera>` (3, H, W) of the env's cameras, a `resnet18` vision backbone,
normalisation modes LeRobot has) and says what is wrong otherwise; the weights and
statistics are read when the policy is built.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dexdash.contract import ACTION_DIM, CAMERAS, OBS_OBJECT_POS, OBS_OBJECT_QUAT, image_obs_key
from dexdash.errors import CheckpointError
from dexdash.io.lerobot_features import ACTION, ENV_STATE, IMAGE_PREFIX, STATE, STATE_KEYS
from dexdash.policy.base import CheckpointInfo

__all__ = [
    "CONFIG_NAME",
    "NORMALIZATION_MODES",
    "SUPPORTED_TYPES",
    "WEIGHTS_NAME",
    "LeRobotPolicyDir",
    "NormalizerStep",
    "is_policy_dir",
    "read_policy_dir",
]

CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
PREPROCESSOR_NAME = "policy_preprocessor.json"
POSTPROCESSOR_NAME = "policy_postprocessor.json"
SUPPORTED_TYPES = ("act", "diffusion")
NORMALIZATION_MODES = ("IDENTITY", "MEAN_STD", "MIN_MAX", "QUANTILES", "QUANTILE10")
# Processor steps that change nothing dexdash hands the policy: batching, the device, an
# empty rename map (a non-empty one is refused: the features must keep the export's names).
_NEUTRAL_STEPS = ("to_batch_processor", "device_processor", "rename_observations_processor")
_NORMALIZER_STEPS = ("normalizer_processor", "unnormalizer_processor")


@dataclass(frozen=True)
class NormalizerStep:
    """A (un)normalizer step: the feature types per key, the mode per type, its stats file."""

    feature_types: dict[str, str]
    norm_map: dict[str, str]
    eps: float
    state_file: Path | None


@dataclass(frozen=True)
class LeRobotPolicyDir:
    """What a LeRobot policy folder holds, checked."""

    path: Path
    type: str
    config: dict[str, Any]
    input_shapes: dict[str, tuple[int, ...]]
    normalizer: NormalizerStep | None
    unnormalizer: NormalizerStep | None

    @property
    def algo_name(self) -> str:
        return f"lerobot_{self.type}"

    def info(self, source: str) -> CheckpointInfo:
        """What the policy is: its type and the dexdash observation keys it reads (a task's
        other object keys join `observation.environment_state` as the export orders them)."""
        low_dim: tuple[str, ...] = STATE_KEYS
        if ENV_STATE in self.input_shapes:
            low_dim += (OBS_OBJECT_POS, OBS_OBJECT_QUAT)
        images = {
            image_obs_key(key[len(IMAGE_PREFIX) :]): shape
            for key, shape in self.input_shapes.items()
            if key.startswith(IMAGE_PREFIX)
        }
        # The robomimic-style modalities say which cameras the env renders, at what size.
        modalities = {
            "observation": {"modalities": {"obs": {"low_dim": list(low_dim), "rgb": list(images)}}}
        }
        return CheckpointInfo(
            source=source,
            path=self.path,
            algo_name=self.algo_name,
            env_metadata=None,
            obs_keys=low_dim + tuple(images),
            horizon=None,
            config={**self.config, **modalities},
            shape_metadata={"all_shapes": images},
        )


def is_policy_dir(path: str | Path) -> bool:
    """Whether `path` is a folder with a LeRobot `config.json`."""
    return Path(path).is_dir() and (Path(path) / CONFIG_NAME).is_file()


def _json(path: Path) -> dict[str, Any]:
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(path, f"cannot be read as JSON: {exc}") from None
    if not isinstance(value, dict):
        raise CheckpointError(path, f"holds a JSON {type(value).__name__}; expected an object")
    return value


def _normalizer(folder: Path, name: str, kind: str) -> NormalizerStep | None:
    path = folder / name
    if not path.is_file():
        raise CheckpointError(folder, f"has no {name}; LeRobot's save_pretrained writes it")
    steps = _json(path).get("steps", [])
    found = None
    for step in steps:
        registry = step.get("registry_name")
        config = step.get("config") or {}
        if registry == kind:
            modes = dict(config.get("norm_map", {}))
            bad = sorted(m for m in modes.values() if m not in NORMALIZATION_MODES)
            if bad:
                raise CheckpointError(
                    path,
                    f"normalisation mode {', '.join(bad)} is not supported; supported: "
                    f"{', '.join(NORMALIZATION_MODES)}",
                )
            state = step.get("state_file")
            found = NormalizerStep(
                feature_types={k: f["type"] for k, f in config.get("features", {}).items()},
                norm_map=modes,
                eps=float(config.get("eps", 1e-8)),
                state_file=folder / state if state else None,
            )
        elif registry == "rename_observations_processor" and config.get("rename_map"):
            raise CheckpointError(
                path, f"renames observations ({config['rename_map']}); dexdash feeds the "
                "export's feature names and runs no rename map",
            )  # fmt: skip
        elif registry not in _NEUTRAL_STEPS and registry not in _NORMALIZER_STEPS:
            raise CheckpointError(
                path,
                f"has the processor step {registry!r}, which dexdash does not run; it runs "
                f"{', '.join(_NEUTRAL_STEPS + _NORMALIZER_STEPS)}",
            )
    return found


def _shapes(config: dict[str, Any], key: str, folder: Path) -> dict[str, tuple[int, ...]]:
    features = config.get(key)
    if not isinstance(features, dict):
        raise CheckpointError(folder / CONFIG_NAME, f"has no {key} object")
    return {name: tuple(int(d) for d in f["shape"]) for name, f in features.items()}


def _check_vision(folder: Path, config: dict[str, Any], images: dict[str, tuple[int, ...]]) -> None:
    """CheckpointError unless the image inputs are what dexdash builds: the env's cameras,
    (3, H, W) of one size, a `resnet18` backbone, no resize, a crop inside the image."""
    where = folder / CONFIG_NAME
    cameras = {IMAGE_PREFIX + c for c in CAMERAS}
    unknown = sorted(set(images) - cameras)
    if unknown:
        raise CheckpointError(
            where,
            f"reads {', '.join(unknown)}; the env's cameras give {', '.join(sorted(cameras))}",
        )
    shapes = set(images.values())
    if len(shapes) > 1 or any(len(s) != 3 or s[0] != 3 for s in shapes):
        raise CheckpointError(
            where, f"reads images of shapes {images}; dexdash renders one (3, H, W) size"
        )
    backbone = config.get("vision_backbone")
    if backbone != "resnet18":
        raise CheckpointError(
            where, f"has the vision backbone {backbone!r}; dexdash builds 'resnet18'"
        )
    for name in ("resize_shape", "replace_final_stride_with_dilation"):
        if config.get(name):
            raise CheckpointError(
                where, f"sets {name} {config[name]}; dexdash runs images without it"
            )
    ((_, height, width),) = shapes
    crop = config.get("crop_shape")
    if crop is not None and not (0 < crop[0] <= height and 0 < crop[1] <= width):
        raise CheckpointError(
            where, f"crops {list(crop)} out of {height}x{width} images; the crop must fit"
        )


def read_policy_dir(path: str | Path) -> LeRobotPolicyDir:
    """Read and check the LeRobot policy folder `path` (no torch, no weights)."""
    folder = Path(path)
    if not is_policy_dir(folder):
        raise CheckpointError(folder, f"is not a LeRobot policy folder (no {CONFIG_NAME})")
    config = _json(folder / CONFIG_NAME)
    kind = config.get("type")
    if kind not in SUPPORTED_TYPES:
        raise CheckpointError(
            folder,
            f"is a LeRobot {kind!r} policy; dexdash runs LeRobot policies of type "
            f"{', '.join(SUPPORTED_TYPES)}",
        )
    if not (folder / WEIGHTS_NAME).is_file():
        raise CheckpointError(folder, f"has no {WEIGHTS_NAME}")
    inputs = _shapes(config, "input_features", folder)
    outputs = _shapes(config, "output_features", folder)
    if outputs != {ACTION: (ACTION_DIM,)}:
        raise CheckpointError(
            folder, f"outputs {outputs}; dexdash's action is {{'action': ({ACTION_DIM},)}}"
        )
    images = [k for k in inputs if k.startswith(IMAGE_PREFIX)]
    unknown = sorted(set(inputs) - {STATE, ENV_STATE, *images})
    if unknown or STATE not in inputs or inputs[STATE] != (ACTION_DIM,):
        raise CheckpointError(
            folder,
            f"reads {inputs}; dexdash feeds {STATE} ({ACTION_DIM},) and optionally "
            f"{ENV_STATE} and {IMAGE_PREFIX}<camera>, as its LeRobot export names them",
        )
    if images:
        _check_vision(folder, config, {k: inputs[k] for k in images})
    return LeRobotPolicyDir(
        path=folder,
        type=str(kind),
        config=config,
        input_shapes=inputs,
        normalizer=_normalizer(folder, PREPROCESSOR_NAME, "normalizer_processor"),
        unnormalizer=_normalizer(folder, POSTPROCESSOR_NAME, "unnormalizer_processor"),
    )
