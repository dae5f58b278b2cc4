"""LeRobot's normalisation of features, from a processor step and its statistics file.

Per feature type the step names a mode: `MEAN_STD` ((x - mean) / (std + eps)), `MIN_MAX`
and the quantile modes `QUANTILES` (q01, q99) and `QUANTILE10` (q10, q90), which map
[low, high] to [-1, 1] (a zero range counts as eps), or `IDENTITY`. A type the step does
not name, or a feature without statistics, passes unchanged. Unnormalising inverts it (with
`std`, not `std + eps`, as LeRobot does).
"""

from __future__ import annotations

import torch
from torch import Tensor

from dexdash.errors import CheckpointError
from dexdash.policy.lerobot.files import NormalizerStep

__all__ = ["Normalizer"]

_RANGES = {"MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99"), "QUANTILE10": ("q10", "q90")}


class Normalizer:
    """(Un)normalises the features of one processor step."""

    def __init__(self, step: NormalizerStep | None) -> None:
        self.step = step
        self.stats: dict[str, dict[str, Tensor]] = {}
        if step is not None and step.state_file is not None:
            from safetensors.torch import load_file

            if not step.state_file.is_file():
                raise CheckpointError(step.state_file, "is missing: the processor names it")
            for flat_key, value in load_file(str(step.state_file)).items():
                key, stat = flat_key.rsplit(".", 1)
                self.stats.setdefault(key, {})[stat] = value.to(torch.float32)

    def _mode(self, key: str) -> str:
        if self.step is None or key not in self.stats:
            return "IDENTITY"
        kind = self.step.feature_types.get(key)
        return self.step.norm_map.get(kind, "IDENTITY") if kind is not None else "IDENTITY"

    def _range(self, mode: str, key: str, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        """The low end and the width of a range mode's interval (a zero width counts as eps)."""
        assert self.step is not None
        low, high = (self.stats[key][name] for name in _RANGES[mode])
        eps = torch.tensor(self.step.eps, dtype=dtype)
        return low, torch.where(high - low == 0, eps, high - low)

    def normalize(self, key: str, value: Tensor) -> Tensor:
        mode = self._mode(key)
        if mode == "IDENTITY":
            return value
        if mode == "MEAN_STD":
            assert self.step is not None
            return (value - self.stats[key]["mean"]) / (self.stats[key]["std"] + self.step.eps)
        low, span = self._range(mode, key, value.dtype)
        return 2 * (value - low) / span - 1

    def unnormalize(self, key: str, value: Tensor) -> Tensor:
        mode = self._mode(key)
        if mode == "IDENTITY":
            return value
        if mode == "MEAN_STD":
            return value * self.stats[key]["std"] + self.stats[key]["mean"]
        low, span = self._range(mode, key, value.dtype)
        if mode == "MIN_MAX":  # LeRobot's order of operations, mode by mode
            return (value + 1) / 2 * span + low
        return (value + 1.0) * span / 2.0 + low
