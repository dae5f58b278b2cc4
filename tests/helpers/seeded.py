"""Deterministic network weights from a formula, so fixtures need not store them.

`seeded_tensor(name, shape)` depends only on the name and shape: numpy's default generator
seeded by the CRC-32 of the name, uniform in +-1/sqrt(fan_in) for weights of two or more
dims, in [0.5, 1.5] for norm weights and variances, in +-0.1 for biases and means. A fixture
generator (with the original code) and a test (with dexdash's) fill their networks alike.
Numpy only.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterable

import numpy as np


def seeded_tensor(name: str, shape: Iterable[int]) -> np.ndarray:
    shape = tuple(int(d) for d in shape)
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    leaf = name.rsplit(".", 1)[-1]
    if len(shape) >= 2:
        bound = 1.0 / math.sqrt(math.prod(shape[1:]))
        return rng.uniform(-bound, bound, shape).astype(np.float32)
    if leaf in ("running_var",) or (leaf == "weight" and len(shape) == 1):
        return rng.uniform(0.5, 1.5, shape).astype(np.float32)
    return rng.uniform(-0.1, 0.1, shape).astype(np.float32)


def seeded_state(shapes: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    """`seeded_tensor` for every floating-point entry of a state dict's names and shapes."""
    return {name: seeded_tensor(name, shape) for name, shape in shapes.items()}
