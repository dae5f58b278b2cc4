"""The per-feature statistics of a LeRobotDataset (`meta/stats.json`, the episodes'
`stats/...` columns): mean, std, min, max, count and the quantiles LeRobot normalises with.

Low-dim features are reduced over frames (one value per dim). Camera images are reduced
per channel over frames and pixels and scaled to [0, 1], with shape (3, 1, 1) as LeRobot
keeps them; since pixels are uint8, a per-channel histogram of the 256 values holds every
statistic exactly, and histograms of episodes add up.
"""

from __future__ import annotations

import numpy as np

__all__ = ["QUANTILES", "image_histogram", "image_stats", "vector_stats"]

# LeRobot's quantiles (q01 ... q99), as its `compute_stats.DEFAULT_QUANTILES`.
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
_LEVELS = 256


def _quantile_key(q: float) -> str:
    return f"q{round(q * 100):02d}"


def vector_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """The statistics of (N, d) values over N (or of (N,) values, each shaped (1,))."""
    array = np.asarray(values, dtype=np.float64)
    if array.ndim == 1:
        array = array[:, None]
    stats = {
        "min": array.min(axis=0),
        "max": array.max(axis=0),
        "mean": array.mean(axis=0),
        "std": array.std(axis=0),
        "count": np.array([array.shape[0]]),
    }
    for q in QUANTILES:
        stats[_quantile_key(q)] = np.quantile(array, q, axis=0)
    return stats


def image_histogram(frames: np.ndarray) -> np.ndarray:
    """(3, 256) counts of each uint8 value per channel of (N, H, W, 3) frames."""
    channels = np.asarray(frames).reshape(-1, frames.shape[-1])
    return np.stack([np.bincount(channels[:, c], minlength=_LEVELS) for c in range(3)])


def _histogram_quantile(counts: np.ndarray, q: float) -> float:
    """The linear-interpolated quantile (numpy's default) of the values a histogram holds."""
    total = int(counts.sum())
    rank = q * (total - 1)
    cumulative = np.cumsum(counts)
    below = int(np.floor(rank))
    low = int(np.searchsorted(cumulative, below, side="right"))
    high = int(np.searchsorted(cumulative, min(below + 1, total - 1), side="right"))
    return low + (rank - below) * (high - low)


def image_stats(histogram: np.ndarray, n_frames: int) -> dict[str, np.ndarray]:
    """The statistics of camera frames from their per-channel histogram, in [0, 1] with
    shape (3, 1, 1); `count` is the number of frames."""
    levels = np.arange(_LEVELS, dtype=np.float64)
    per_channel: dict[str, list[float]] = {k: [] for k in ("min", "max", "mean", "std")}
    quantiles: dict[str, list[float]] = {_quantile_key(q): [] for q in QUANTILES}
    for counts in np.asarray(histogram):
        total = counts.sum()
        mean = float((counts * levels).sum() / total)
        present = np.flatnonzero(counts)
        per_channel["min"].append(float(present[0]))
        per_channel["max"].append(float(present[-1]))
        per_channel["mean"].append(mean)
        per_channel["std"].append(float(np.sqrt((counts * (levels - mean) ** 2).sum() / total)))
        for q in QUANTILES:
            quantiles[_quantile_key(q)].append(_histogram_quantile(counts, q))
    stats = {
        key: np.asarray(values).reshape(3, 1, 1) / (_LEVELS - 1)
        for key, values in {**per_channel, **quantiles}.items()
    }
    stats["count"] = np.array([int(n_frames)])
    return stats
