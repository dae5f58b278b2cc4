"""Per-episode seeds: episode i of a run always gets the same seed, whoever runs it."""

from __future__ import annotations

import numpy as np


def derive_seed(base_seed: int, episode_index: int) -> int:
    """A 32-bit seed for episode `episode_index` of a run seeded with `base_seed`."""
    if base_seed < 0 or episode_index < 0:
        raise ValueError(
            f"seeds and episode indices must be >= 0, got {base_seed} and {episode_index}"
        )
    return int(np.random.SeedSequence([base_seed, episode_index]).generate_state(1)[0])
