"""The camera images and point clouds stored in a finished episode's HDF5 file.

An episode recorded with its observations (`dataset_obs`) holds `data/<demo>/obs/<key>`, one
entry per step (`obs[t]`: what the policy saw before action t). These read one step of one
key (an h5py slice, not the whole stack: a slider over a long episode reads a few kB per
move), and say which vision keys a file holds. Messages name the file as the caller calls it
(`name`: the artifact name relative to its job's folder), never by its path on the server.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from dexdash.errors import DexdashError
from dexdash.viz.observations import IMAGE_SUFFIX, POINTCLOUD_KEY, encode_png

if TYPE_CHECKING:
    import h5py

__all__ = [
    "ObservationNotFoundError",
    "RecordedVision",
    "read_recorded_image",
    "read_recorded_vision",
    "recorded_image_png",
]


class ObservationNotFoundError(DexdashError, LookupError):
    """An episode file without that observation key, or without that step."""


@dataclass(frozen=True)
class RecordedVision:
    """The vision keys of a recorded episode and its number of observations (steps)."""

    demo: str
    n_steps: int
    keys: dict[str, Literal["image", "pointcloud"]]
    shapes: dict[str, tuple[int, ...]]  # of one step


def _open(path: Path, name: str) -> h5py.File:
    import h5py

    if not path.is_file():
        raise ObservationNotFoundError(f"{name}: no such file (the episode was not recorded)")
    try:
        return h5py.File(path, "r")
    except OSError:  # h5py's message names the path: not told to the API's readers
        raise ObservationNotFoundError(f"{name}: not a readable HDF5 file") from None


def _demo(file: h5py.File, name: str, episode_index: int) -> str:
    data = file.get("data")
    demos = sorted(data.keys()) if data is not None else []
    wanted = f"demo_{episode_index}"
    if wanted in demos:
        return wanted
    if len(demos) == 1:
        return demos[0]
    raise ObservationNotFoundError(
        f"{name}: no demo {wanted!r}; valid: {', '.join(demos) or 'none'}"
    )


def _kind(key: str, shape: tuple[int, ...]) -> Literal["image", "pointcloud"] | None:
    if key.endswith(IMAGE_SUFFIX) and len(shape) == 4 and shape[3] == 3:
        return "image"
    if key == POINTCLOUD_KEY and len(shape) == 3 and shape[2] >= 6:
        return "pointcloud"
    return None


def read_recorded_vision(path: Path, *, name: str, episode_index: int) -> RecordedVision:
    """Which images and clouds `path` holds for episode `episode_index` (none: empty keys)."""
    with _open(path, name) as file:
        demo = _demo(file, name, episode_index)
        obs = file["data"][demo].get("obs")
        keys: dict[str, Literal["image", "pointcloud"]] = {}
        shapes: dict[str, tuple[int, ...]] = {}
        n_steps = 0
        for key in sorted(obs.keys()) if obs is not None else []:
            shape = tuple(int(n) for n in obs[key].shape)
            kind = _kind(key, shape)
            if kind is not None:
                keys[key] = kind
                shapes[key] = shape[1:]
                n_steps = max(n_steps, shape[0])
        return RecordedVision(demo=demo, n_steps=n_steps, keys=keys, shapes=shapes)


def read_recorded_image(
    path: Path, key: str, step: int, *, name: str, episode_index: int
) -> np.ndarray:
    """The image `key` of step `step` (H x W x 3, uint8)."""
    with _open(path, name) as file:
        demo = _demo(file, name, episode_index)
        obs = file["data"][demo].get("obs")
        images = [k for k in (obs.keys() if obs is not None else ()) if k.endswith(IMAGE_SUFFIX)]
        if key not in images:
            raise ObservationNotFoundError(
                f"{name} {demo}: no image {key!r}; valid: {', '.join(sorted(images)) or 'none'}"
                + ("" if obs is not None else " (the job ran without dataset_obs)")
            )
        dataset = obs[key]
        n = int(dataset.shape[0])
        if not 0 <= step < n:
            raise ObservationNotFoundError(
                f"{name} {demo}: no step {step} of {key!r}; valid: 0 to {n - 1}"
            )
        image = np.asarray(dataset[step])
    if image.ndim != 3 or image.shape[2] != 3:
        raise ObservationNotFoundError(f"{name} {demo}: {key!r} is not RGB ({image.shape})")
    return image


def recorded_image_png(path: Path, key: str, step: int, *, name: str, episode_index: int) -> bytes:
    """`read_recorded_image` as PNG."""
    return encode_png(
        read_recorded_image(path, key, step, name=name, episode_index=episode_index),
        compress_level=6,
    )
