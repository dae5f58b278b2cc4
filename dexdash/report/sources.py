"""What `dexdash report` reads: the stats JSON of `dexdash eval --json_path` (with its
per-episode table under "episodes"), and the episode videos beside it when asked
(`--videos DIR`: the `--per_episode_video` directory)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dexdash.errors import DexdashError
from dexdash.trackers.record import EpisodeRow, RunRecord

__all__ = ["record_of_stats_json"]


def record_of_stats_json(path: Path, *, videos: Path | None = None) -> RunRecord:
    """The run of a stats JSON; DexdashError when it is no such file (a sweep's JSON, a
    rate measurement), saying which are."""
    try:
        stats: Any = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise DexdashError(f"{path}: cannot read it as JSON: {exc}") from None
    if not isinstance(stats, dict) or not isinstance(stats.get("episodes"), list):
        raise DexdashError(
            f"{path} holds no per-episode table ('episodes'): give the stats JSON of a "
            "`dexdash eval --json_path` run, or a server's job (--server URL --job ID) or "
            "sweep (--server URL --sweep ID)"
        )
    rows = []
    for row in stats["episodes"]:
        index = int(row["index"])
        video = None if videos is None else videos / f"episode_{index:04d}.mp4"
        rows.append(
            EpisodeRow(
                index=index,
                seed=int(row["seed"]),
                success=row.get("success"),
                steps=int(row.get("steps", 0)),
                seconds=float(row.get("seconds", 0.0)),
                latency_ms=0.0,  # the table has each run's latency, not each episode's
                error=row.get("error"),
                video=None if video is None or not video.is_file() else str(video),
            )
        )
    settings = {
        "file": str(path),
        "episodes": stats.get("Num_Episode"),
        "mean policy latency (ms)": 1000.0 * float(stats.get("Policy_Latency_Mean_s", 0.0)),
        "control rate (Hz)": stats.get("Control_Rate_Hz"),
    }
    return RunRecord(
        name=path.stem,
        settings=settings,
        episodes=tuple(rows),
        early_stop=stats.get("Early_Stop"),
        stats={k: v for k, v in stats.items() if k != "episodes"},
    )
