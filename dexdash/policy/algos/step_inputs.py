"""One observation as a policy's network reads it: low-dim features and vision arrays.

`step_inputs` prepares one observation (normalised low-dim features, checked images,
subsampled point clouds); `batch_inputs` / `stack_inputs` stack them to (B, ...) or
(B, To, ...); `StepInputs.tensors` hands them to torch. A point cloud is subsampled from
a generator of its row, seeded from the episode's seed, so the same seed gives the same
points (DexCap draws them unseeded).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from dexdash.policy.checkpoint.obs_spec import ObsSpec

__all__ = ["StepInputs", "batch_inputs", "cloud_generators", "stack_inputs", "step_inputs"]

_CLOUD_STREAM = 2  # the seed's stream for point-cloud subsampling (0 and 1 are the env's)


@dataclass
class StepInputs:
    """Low-dim features (..., D) float32 and vision arrays (..., H, W, 3) / (..., n, C)."""

    lowdim: np.ndarray
    vision: dict[str, np.ndarray] = field(default_factory=dict)

    def tensors(self, device: torch.device | str) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        lowdim = torch.as_tensor(self.lowdim, dtype=torch.float32, device=device)
        vision = {k: torch.as_tensor(v, device=device) for k, v in self.vision.items()}
        return lowdim, vision


def seeded_generators(seeds: Sequence[int]) -> list[torch.Generator]:
    """One torch generator per row, seeded with its episode's seed (on the CPU)."""
    return [torch.Generator(device="cpu").manual_seed(int(s)) for s in seeds]


def cloud_generators(
    spec: ObsSpec, seeds: Sequence[int] | None, n: int
) -> list[np.random.Generator] | None:
    """One subsampling generator a row for a policy that reads point clouds (None if not):
    seeded from the episode seeds when given, else from fresh entropy."""
    if not spec.has_pointcloud:
        return None
    if seeds is None:
        return [np.random.default_rng() for _ in range(n)]
    return [np.random.default_rng([int(s), _CLOUD_STREAM]) for s in seeds]


def step_inputs(
    spec: ObsSpec,
    obs: Mapping[str, Any],
    rngs: Sequence[np.random.Generator] | None = None,
    row: int = 0,
) -> StepInputs:
    """The inputs of one observation of batch row `row`."""
    vision = spec.vision_inputs(obs, None if rngs is None else rngs[row]) if spec.vision else {}
    return StepInputs(spec.features(obs), vision)


def _stack(items: Sequence[StepInputs], axis_name: str) -> StepInputs:
    lowdim = np.stack([i.lowdim for i in items])
    vision = {}
    for key in items[0].vision:
        arrays = [i.vision[key] for i in items]
        shapes = {a.shape for a in arrays}
        if len(shapes) > 1:
            raise ValueError(
                f"{key!r} has shapes {sorted(shapes)} across the {axis_name}; the observations "
                "of one batch must have one shape (a point cloud: one number of points)"
            )
        vision[key] = np.stack(arrays)
    return StepInputs(lowdim, vision)


def batch_inputs(items: Sequence[StepInputs]) -> StepInputs:
    """Rows stacked to (B, ...)."""
    return _stack(items, "batch")


def stack_inputs(histories: Sequence[Sequence[StepInputs]]) -> StepInputs:
    """Histories of `To` steps per row stacked to (B, To, ...)."""
    return _stack([_stack(h, "observation history") for h in histories], "batch")
